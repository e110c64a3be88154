"""Flow matching for the action head: the same UNet predicts a velocity instead of a noise.

Conditional flow matching with straight (rectified) paths, Lipman et al. 2023 ("Flow Matching for
Generative Modeling") and Liu et al. 2023 ("Flow Straight and Fast"), as pi0 (Black et al. 2024)
uses for its action expert: a normalised action chunk ``x1`` and a noise draw ``x0`` are joined
by ``x_t = t * x1 + (1 - t) * x0``, t in [0, 1], whose velocity is ``x1 - x0`` at every t; the
network learns that velocity (MSE), and a rollout integrates it from noise at t = 0 to an action
chunk at t = 1 with a few Euler steps. The paths are straight, so few steps lose little; DDIM
needs its noise schedule to be traversed in comparable steps.

Training draws t uniformly (the original recipe; pi0 skews it towards noise with a Beta, which
is a setting to choose on development trials, not here). The UNet's step embedding reads
``t * time_scale`` (the diffusion head's step count, 100 by default), so both heads feed it
inputs of the same range.

Written here rather than taken from a library: the whole method is the interpolation, its
velocity and an Euler loop (a dozen lines); ``torchcfm`` or ``flow_matching`` would add a
dependency for them.
"""

from __future__ import annotations

import torch
from torch import Tensor

from mmil.errors import ConfigError


class FlowMatching:
    """Straight-path flow matching between noise (t = 0) and normalised actions (t = 1).

    Args:
        time_scale: factor from flow time t in [0, 1] to the step embedding's input.
        clip_sample: clip the final sample to ``[-clip_range, clip_range]`` (the actions are
            normalised to [-1, 1], as the diffusion head clips its clean-sample estimate).
        clip_range: the clipping bound.

    Examples:
        >>> flow = FlowMatching(time_scale=100)
        >>> flow.times(4).tolist()
        [0.0, 0.25, 0.5, 0.75]
        >>> flow.model_times(flow.times(2)).tolist()
        [0.0, 50.0]
        >>> x1, x0 = torch.ones(1, 2), torch.zeros(1, 2)
        >>> flow.interpolate(x1, x0, torch.tensor([0.25])).tolist()
        [[0.25, 0.25]]
    """

    def __init__(
        self, time_scale: float = 100.0, clip_sample: bool = True, clip_range: float = 1.0
    ) -> None:
        if time_scale <= 0:
            raise ConfigError(f"time_scale must be > 0, got {time_scale}")
        self.time_scale = float(time_scale)
        self.clip_sample = clip_sample
        self.clip_range = clip_range

    @staticmethod
    def interpolate(target: Tensor, noise: Tensor, t: Tensor) -> Tensor:
        """``x_t = t * target + (1 - t) * noise`` for times ``t`` [B] (broadcast over the rest)."""
        t = t.to(target.dtype).reshape(t.shape + (1,) * (target.ndim - t.ndim))
        return t * target + (1 - t) * noise

    @staticmethod
    def velocity(target: Tensor, noise: Tensor) -> Tensor:
        """The straight path's velocity ``target - noise`` (the regression target)."""
        return target - noise

    def model_times(self, t: Tensor) -> Tensor:
        """Flow times in [0, 1] -> the UNet step embedding's input."""
        return t * self.time_scale

    @staticmethod
    def times(num_steps: int) -> Tensor:
        """The Euler grid's start times ``k / n``, k = 0..n-1 (float32 [n])."""
        if num_steps < 1:
            raise ConfigError(f"the flow head's inference steps must be >= 1, got {num_steps}")
        return torch.arange(num_steps, dtype=torch.float32) / num_steps

    def euler_step(self, velocity: Tensor, dt: float, sample: Tensor, last: bool) -> Tensor:
        """``sample + dt * velocity``; the last step clips to the action range."""
        x = sample + dt * velocity
        if last and self.clip_sample:
            x = x.clamp(-self.clip_range, self.clip_range)
        return x
