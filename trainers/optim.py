"""Optimisation pieces of Diffusion Policy training: AdamW, warm-up + cosine, EMA of weights.

The EMA follows the DP reference: after ``n`` updates the decay is
``min(max_decay, 1 - (1 + n) ** -power)`` (power 0.75), so early weights are forgotten quickly
and the average settles at ``max_decay``. It is built on ``torch.optim.swa_utils.AveragedModel``
(whose ``n_averaged`` counter drives the schedule); the EMA policy is ``ema.module``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import Tensor, nn
from torch.optim.lr_scheduler import LambdaLR
from torch.optim.swa_utils import AveragedModel

from mmil.config.train_config import TrainConfig


def make_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    """AdamW over every trainable parameter with the config's lr, betas and weight decay."""
    params = [p for p in model.parameters() if p.requires_grad]
    return torch.optim.AdamW(
        params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas), weight_decay=cfg.optim.weight_decay
    )


def warmup_cosine(warmup_steps: int, total_steps: int) -> Callable[[int], float]:
    """Learning-rate factor: linear from 0 over ``warmup_steps``, then cosine down to 0.

    Examples:
        >>> f = warmup_cosine(10, 110)
        >>> f(0), f(10), round(f(60), 3), f(110)
        (0.0, 1.0, 0.5, 0.0)
    """

    def factor(step: int) -> float:
        if step < warmup_steps:
            return step / max(1, warmup_steps)
        progress = (step - warmup_steps) / max(1, total_steps - warmup_steps)
        return 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    return factor


def kl_weight(step: int, warmup: int) -> float:
    """Factor on the VIBs' beta before gradient step ``step`` (0-based): linear from 0 over
    ``warmup`` steps, then 1 (KL annealing, Bowman et al. 2016); always 1 when ``warmup`` is 0.

    Examples:
        >>> kl_weight(0, 0), kl_weight(0, 100), kl_weight(50, 100), kl_weight(300, 100)
        (1.0, 0.0, 0.5, 1.0)
    """
    return 1.0 if warmup <= 0 else min(1.0, step / warmup)


def make_scheduler(optimizer: torch.optim.Optimizer, cfg: TrainConfig) -> LambdaLR:
    """Warm-up + cosine as a ``LambdaLR`` (its state_dict holds no code for a plain function)."""
    return LambdaLR(optimizer, warmup_cosine(cfg.optim.warmup_steps, cfg.optim.steps))


def ema_decay(num_updates: int, power: float, max_decay: float) -> float:
    """EMA decay after ``num_updates`` previous updates (0 on the first: copy the weights).

    Examples:
        >>> ema_decay(0, 0.75, 0.999), round(ema_decay(1, 0.75, 0.999), 3), ema_decay(10**9, 0.75, 0.999)
        (0.0, 0.405, 0.999)
    """
    if num_updates <= 0:
        return 0.0
    return min(max_decay, 1.0 - (1.0 + num_updates) ** -power)


def make_ema(model: nn.Module, power: float, max_decay: float) -> AveragedModel:
    """An ``AveragedModel`` keeping the DP-style EMA of ``model``'s parameters and buffers.

    Non-floating buffers (counters, indices) are copied, never averaged.

    Examples:
        >>> net = nn.Linear(2, 2)
        >>> ema = make_ema(net, 0.75, 0.999)
        >>> ema.update_parameters(net)
        >>> torch.equal(ema.module.weight, net.weight)
        True
    """

    def average(ema_value: Tensor, value: Tensor, num_averaged: Tensor) -> Tensor:
        if not ema_value.is_floating_point():
            return value
        decay = ema_decay(int(num_averaged), power, max_decay)
        return ema_value.lerp(value.to(ema_value.dtype), 1.0 - decay)

    ema = AveragedModel(model, avg_fn=average, use_buffers=True)
    ema.requires_grad_(False)
    return ema
