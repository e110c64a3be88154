"""The policy's batch contract as code: its keys, and random batches that satisfy it.

Random batches are for tests and benchmarks of any layer that talks to the policy (trainer,
evaluator), so that they need no dataset.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from mmil.keys import ACTION, PROPRIO, rgb_key
from mmil.policies.config import PolicyConfig


def random_batch(
    config: PolicyConfig,
    batch_size: int,
    seed: int = 0,
    with_action: bool = True,
    n_steps: int | None = None,
) -> TensorDict:
    """A random batch [B] with the contract of docs/ARCHITECTURE.md.

    ``rgb`` uint8 [B, To, 3, h, w] per view, ``proprio`` float32 [B, To, P] and (optionally)
    ``action`` float32 [B, Tp, 7]. ``n_steps`` overrides To (e.g. 1 for single env steps).

    Examples:
        >>> td = random_batch(PolicyConfig.preset("smoke"), 4)
        >>> td[ACTION].shape
        torch.Size([4, 8, 7])
    """
    gen = torch.Generator().manual_seed(seed)
    steps = config.n_obs_steps if n_steps is None else n_steps
    data = {
        rgb_key(cam): torch.randint(
            0, 256, (batch_size, steps, 3, *config.image_shape), generator=gen, dtype=torch.uint8
        )
        for cam in config.views
    }
    data[PROPRIO] = torch.randn(batch_size, steps, config.proprio_dim, generator=gen)
    if with_action:
        data[ACTION] = torch.randn(batch_size, config.horizon, config.action_dim, generator=gen)
    return TensorDict(data, batch_size=[batch_size])
