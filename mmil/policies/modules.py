"""TensorDictModule wrapper of the policy's chunk prediction (the edge towards TorchRL)."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import Tensor, nn

from mmil.keys import ACTION_CHUNK, PROPRIO, attention_key, rgb_key
from mmil.policies.policy import DiffusionPolicy


class _ChunkPredictor(nn.Module):
    """Positional tensors (images of each view, proprio) -> (chunk, attention maps...)."""

    def __init__(self, policy: DiffusionPolicy, generator: torch.Generator | None) -> None:
        super().__init__()
        self.policy = policy
        self.generator = generator

    def forward(self, *tensors: Tensor) -> tuple[Tensor, ...]:
        cfg = self.policy.config
        obs = TensorDict(
            {**{rgb_key(c): t for c, t in zip(cfg.views, tensors)}, PROPRIO: tensors[-1]},
            batch_size=tensors[-1].shape[:1],
        )
        chunk = self.policy.predict_action_chunk(obs, self.generator)
        return (chunk, *(self.policy.last_attention[c] for c in cfg.attention_views))


def make_chunk_module(
    policy: DiffusionPolicy, generator: torch.Generator | None = None
) -> TensorDictModule:
    """Wrap :meth:`DiffusionPolicy.predict_action_chunk` as a ``TensorDictModule``.

    Key contract (batch size [B])::

        in:  ("observation", cam, "rgb") uint8 [B, To, 3, h, w] for cam in config.views,
             ("observation", "proprio") float32 [B, To, P]
        out: "action_chunk" float32 [B, Tp, 7] (unnormalised),
             ("attention", cam, "map") float32 [B, 1, h', w'] for each attention camera (am)

    Examples:
        >>> from mmil.policies import PolicyConfig
        >>> module = make_chunk_module(DiffusionPolicy(PolicyConfig.preset("smoke", method="am")))
        >>> module.out_keys[0]
        'action_chunk'
    """
    cfg = policy.config
    return TensorDictModule(
        _ChunkPredictor(policy, generator),
        in_keys=[*(rgb_key(c) for c in cfg.views), PROPRIO],
        out_keys=[ACTION_CHUNK, *(attention_key(c) for c in cfg.attention_views)],
    )
