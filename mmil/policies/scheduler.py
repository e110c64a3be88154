"""DDPM noise schedule for training and DDIM / DPM-Solver++ / DDPM samplers for inference.

Written here instead of depending on ``diffusers``: the policy needs a few dozen lines (one beta
schedule, epsilon prediction, sample clipping, deterministic DDIM), and ``diffusers`` would add a
large dependency (and its hub machinery) to a project that must run offline. The formulas follow
Ho et al. 2020 (DDPM) and Song et al. 2021 (DDIM, eta = 0), with the ``squaredcos_cap_v2`` betas of
Nichol & Dhariwal 2021 and "leading" timestep spacing.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from mmil.errors import ConfigError, check_choice


def squaredcos_cap_v2_betas(num_steps: int, max_beta: float = 0.999) -> Tensor:
    """Betas whose cumulative product follows ``cos((t + 0.008) / 1.008 * pi / 2) ** 2``."""

    def alpha_bar(t: float) -> float:
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    betas = [
        min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
        for i in range(num_steps)
    ]
    return torch.tensor(betas, dtype=torch.float64)


def randn(
    shape: tuple[int, ...] | torch.Size,
    generator: torch.Generator | None,
    device: torch.device,
    dtype: torch.dtype = torch.float32,
) -> Tensor:
    """Standard normal noise drawn on the generator's device (so a CPU generator seeds GPU runs)."""
    if generator is None:
        return torch.randn(shape, device=device, dtype=dtype)
    out = torch.randn(shape, generator=generator, device=generator.device, dtype=dtype)
    return out.to(device)


class NoiseScheduler(nn.Module):
    """Forward noising (training) and reverse steps (sampling) of a discrete diffusion.

    The model predicts the noise epsilon. Buffers are float64 internally for exact closed-form
    tests and cast to the sample's dtype when used.

    Args:
        num_train_timesteps: number T of DDPM steps.
        beta_schedule: ``"squaredcos_cap_v2"`` or ``"linear"`` (1e-4 to 0.02).
        clip_sample: clip the predicted clean sample to ``[-clip_range, clip_range]``.
        clip_range: the clipping bound.

    Examples:
        >>> sched = NoiseScheduler(100)
        >>> sched.ddim_timesteps(8).tolist()
        [84, 72, 60, 48, 36, 24, 12, 0]
    """

    def __init__(
        self,
        num_train_timesteps: int = 100,
        beta_schedule: str = "squaredcos_cap_v2",
        clip_sample: bool = True,
        clip_range: float = 1.0,
    ) -> None:
        super().__init__()
        check_choice("beta_schedule", beta_schedule, ("squaredcos_cap_v2", "linear"))
        if num_train_timesteps < 1:
            raise ConfigError(f"num_train_timesteps must be >= 1, got {num_train_timesteps}")
        if beta_schedule == "squaredcos_cap_v2":
            betas = squaredcos_cap_v2_betas(num_train_timesteps)
        else:
            betas = torch.linspace(1e-4, 0.02, num_train_timesteps, dtype=torch.float64)
        alphas = 1.0 - betas
        self.num_train_timesteps = num_train_timesteps
        self.clip_sample = clip_sample
        self.clip_range = clip_range
        # Non-persistent: they are a pure function of the config, so checkpoints stay small.
        self.register_buffer("betas", betas, persistent=False)
        self.register_buffer("alphas_cumprod", torch.cumprod(alphas, 0), persistent=False)

    def _abar(self, t: Tensor, like: Tensor) -> Tensor:
        """alpha_bar at integer steps ``t`` (-1 means 'before the first step' = 1.0)."""
        padded = torch.cat([self.alphas_cumprod.new_ones(1), self.alphas_cumprod])
        abar = padded[t.long() + 1].to(like.dtype)
        return abar.reshape(abar.shape + (1,) * (like.ndim - abar.ndim))

    def add_noise(self, sample: Tensor, noise: Tensor, timesteps: Tensor) -> Tensor:
        """q(x_t | x_0): ``sqrt(abar_t) * sample + sqrt(1 - abar_t) * noise``; t of shape [B]."""
        abar = self._abar(timesteps, sample)
        return abar.sqrt() * sample + (1 - abar).sqrt() * noise

    def ddim_timesteps(self, num_inference_steps: int) -> Tensor:
        """Descending steps with 'leading' spacing: ``(arange(n) * (T // n))[::-1]``."""
        if not 1 <= num_inference_steps <= self.num_train_timesteps:
            raise ConfigError(
                f"num_inference_steps must be in 1..{self.num_train_timesteps}, "
                f"got {num_inference_steps}"
            )
        ratio = self.num_train_timesteps // num_inference_steps
        return (torch.arange(num_inference_steps) * ratio).flip(0)

    def _predict_x0(self, eps: Tensor, t: Tensor, sample: Tensor) -> Tensor:
        abar = self._abar(t, sample)
        x0 = (sample - (1 - abar).sqrt() * eps) / abar.sqrt()
        if self.clip_sample:
            x0 = x0.clamp(-self.clip_range, self.clip_range)
        return x0

    def ddim_step(self, eps: Tensor, t: int, prev_t: int, sample: Tensor) -> Tensor:
        """Deterministic DDIM (eta = 0) from step ``t`` to ``prev_t`` (-1 after the last step)."""
        t_tensor = torch.tensor([t], device=sample.device)
        x0 = self._predict_x0(eps, t_tensor, sample)
        abar_prev = self._abar(torch.tensor([prev_t], device=sample.device), sample)
        return abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * eps

    def dpm_solver_step(
        self, eps: Tensor, t: int, prev_t: int, sample: Tensor, previous: tuple[Tensor, int] | None
    ) -> tuple[Tensor, tuple[Tensor, int]]:
        """One step of DPM-Solver++(2M) (Lu et al. 2022, multistep, data prediction) t -> prev_t.

        It extrapolates the clean-sample prediction linearly in log-SNR from this step's and the
        previous step's (``previous`` = (x0, t) of the last call, None at the first step), which
        makes it second order where DDIM is first order, at the same cost per step. The first
        step and the last (to ``prev_t == -1``, where the noise level is 0) are first order,
        i.e. DDIM, as the reference implementation does for few steps ("lower order final").

        Returns:
            ``(x at prev_t, (x0, t))``; pass the second item as ``previous`` to the next call.
        """
        dev = sample.device

        def abar_and_log_snr(step: int) -> tuple[Tensor, Tensor]:
            # lambda = log(alpha / sigma) = 0.5 * log(abar / (1 - abar))
            abar = self._abar(torch.tensor([step], device=dev), sample)
            return abar, 0.5 * (abar.log() - (1 - abar).log())

        x0 = self._predict_x0(eps, torch.tensor([t], device=dev), sample)
        if prev_t < 0:
            return x0, (x0, t)
        abar_t, lam_t = abar_and_log_snr(t)
        abar_next, lam_next = abar_and_log_snr(prev_t)
        h = lam_next - lam_t
        data = x0
        if previous is not None:
            x0_prev, t_prev = previous
            r = (lam_t - abar_and_log_snr(t_prev)[1]) / h
            data = (1 + 1 / (2 * r)) * x0 - (1 / (2 * r)) * x0_prev
        ratio = ((1 - abar_next) / (1 - abar_t)).sqrt()
        x_next = ratio * sample - abar_next.sqrt() * torch.expm1(-h) * data
        return x_next, (x0, t)

    def ddpm_step(
        self, eps: Tensor, t: int, sample: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """Ancestral DDPM step t -> t - 1 with the posterior mean and 'fixed_small' variance."""
        dev = sample.device
        abar_t = self._abar(torch.tensor([t], device=dev), sample)
        abar_prev = self._abar(torch.tensor([t - 1], device=dev), sample)
        beta_t = self.betas[t].to(sample.dtype)
        x0 = self._predict_x0(eps, torch.tensor([t], device=dev), sample)
        coef_x0 = abar_prev.sqrt() * beta_t / (1 - abar_t)
        coef_xt = (1 - beta_t).sqrt() * (1 - abar_prev) / (1 - abar_t)
        mean = coef_x0 * x0 + coef_xt * sample
        if t == 0:
            return mean
        variance = (beta_t * (1 - abar_prev) / (1 - abar_t)).clamp(min=1e-20)
        noise = randn(sample.shape, generator, dev, sample.dtype)
        return mean + variance.sqrt() * noise
