"""NoiseScheduler against closed-form values."""

import math

import pytest
import torch

from mmil.errors import ConfigError
from mmil.policies import NoiseScheduler
from mmil.policies.scheduler import squaredcos_cap_v2_betas


def _abar(t: float) -> float:
    return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2


def test_squaredcos_betas_follow_the_cosine_alpha_bar():
    betas = squaredcos_cap_v2_betas(100)
    assert betas[0].item() == pytest.approx(1 - _abar(0.01) / _abar(0.0), rel=1e-12)
    assert betas[50].item() == pytest.approx(1 - _abar(0.51) / _abar(0.50), rel=1e-12)
    assert betas[-1].item() == pytest.approx(0.999)  # capped: alpha_bar(1) is ~0


def test_alphas_cumprod_is_cumulative_product():
    sched = NoiseScheduler(100)
    expected = torch.cumprod(1 - squaredcos_cap_v2_betas(100), 0)
    torch.testing.assert_close(sched.alphas_cumprod, expected)
    # With the cosine schedule, alpha_bar_t tracks alpha_bar(t + 1) / alpha_bar(0).
    assert sched.alphas_cumprod[49].item() == pytest.approx(_abar(0.5) / _abar(0.0), rel=1e-9)


def test_linear_schedule_spans_its_end_points():
    sched = NoiseScheduler(10, beta_schedule="linear")
    assert sched.betas[0].item() == pytest.approx(1e-4)
    assert sched.betas[-1].item() == pytest.approx(0.02)


def test_add_noise_is_the_closed_form_forward_process():
    sched = NoiseScheduler(100)
    x0, noise = torch.randn(3, 16, 7), torch.randn(3, 16, 7)
    t = torch.tensor([0, 40, 99])
    out = sched.add_noise(x0, noise, t)
    abar = sched.alphas_cumprod[t].float()[:, None, None]
    torch.testing.assert_close(out, abar.sqrt() * x0 + (1 - abar).sqrt() * noise)


def test_ddim_timesteps_use_leading_spacing():
    sched = NoiseScheduler(100)
    assert sched.ddim_timesteps(8).tolist() == [84, 72, 60, 48, 36, 24, 12, 0]
    assert sched.ddim_timesteps(100).tolist() == list(range(99, -1, -1))
    with pytest.raises(ConfigError, match="num_inference_steps must be in 1..100"):
        sched.ddim_timesteps(101)


def test_ddim_with_the_true_noise_recovers_the_clean_sample():
    # If the model predicted exactly the noise used, every DDIM step stays on the same
    # trajectory and the chain ends at x0 (alpha_bar after the last step is 1).
    sched = NoiseScheduler(100, clip_sample=False)
    x0, noise = torch.rand(2, 8, 7) * 2 - 1, torch.randn(2, 8, 7)
    steps = sched.ddim_timesteps(8).tolist()
    x = sched.add_noise(x0, noise, torch.tensor([steps[0]] * 2))
    for t, prev in zip(steps, [*steps[1:], -1]):
        x = sched.ddim_step(noise, t, prev, x)
    torch.testing.assert_close(x, x0, atol=1e-5, rtol=1e-5)


def test_clip_sample_bounds_the_predicted_clean_sample():
    sched = NoiseScheduler(100, clip_sample=True)
    x = torch.full((1, 8, 7), 50.0)
    out = sched.ddim_step(torch.zeros_like(x), 0, -1, x)
    assert out.abs().max().item() == pytest.approx(1.0)


def test_ddpm_last_step_is_the_posterior_mean_without_noise():
    sched = NoiseScheduler(100, clip_sample=False)
    x0, noise = torch.randn(2, 8, 7), torch.randn(2, 8, 7)
    x1 = sched.add_noise(x0, noise, torch.tensor([0, 0]))
    # At t = 0, alpha_bar_prev = 1, so the posterior mean is x0_hat = x0 exactly.
    out = sched.ddpm_step(noise, 0, x1)
    # float32: x0_hat divides by sqrt(alpha_bar_0) of a near-1 value, hence 1e-4.
    torch.testing.assert_close(out, x0, atol=1e-4, rtol=1e-4)


def test_ddpm_step_is_reproducible_under_a_generator():
    sched = NoiseScheduler(100)
    x, eps = torch.randn(2, 8, 7), torch.randn(2, 8, 7)
    a = sched.ddpm_step(eps, 50, x, torch.Generator().manual_seed(3))
    b = sched.ddpm_step(eps, 50, x, torch.Generator().manual_seed(3))
    torch.testing.assert_close(a, b)


def test_raises_on_unknown_beta_schedule():
    with pytest.raises(ConfigError, match="unknown beta_schedule 'sigmoid'"):
        NoiseScheduler(100, beta_schedule="sigmoid")
