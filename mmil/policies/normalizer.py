"""Min-max normalisation of actions and proprioception to [-1, 1], and of uint8 images.

The statistics are buffers, so they travel inside the policy's ``state_dict`` and a loaded policy
normalises exactly as the trained one did.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from mmil.errors import DatasetError, PolicyInputError
from mmil.keys import ACTION_DIM


def _affine(low: Tensor, high: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Scale and offset mapping [low, high] to [-1, 1]; constant dims map to 0 instead."""
    span = high - low
    constant = span < eps
    # A constant dimension would divide by ~0: keep unit scale and centre it on its value.
    scale = torch.where(constant, torch.ones_like(span), 2.0 / span.clamp(min=eps))
    offset = torch.where(constant, -(high + low) / 2, -1.0 - scale * low)
    return scale, offset


class Normalizer(nn.Module):
    """Per-dimension affine maps for actions and proprio; images uint8 [0, 255] -> [-1, 1].

    An unfitted normalizer is the identity for actions and proprio.

    Args:
        action_dim: size of one action.
        proprio_dim: size of the proprioception vector.

    Examples:
        >>> actions, proprio = torch.rand(100, 7), torch.rand(100, 4)
        >>> norm = Normalizer.fit(actions, proprio)
        >>> bool(norm.normalize_action(actions).abs().max() <= 1.0 + 1e-6)
        True
        >>> torch.allclose(norm.unnormalize_action(norm.normalize_action(actions)), actions, atol=1e-6)
        True
    """

    def __init__(self, action_dim: int = ACTION_DIM, proprio_dim: int = 8) -> None:
        super().__init__()
        self.register_buffer("action_scale", torch.ones(action_dim))
        self.register_buffer("action_offset", torch.zeros(action_dim))
        self.register_buffer("proprio_scale", torch.ones(proprio_dim))
        self.register_buffer("proprio_offset", torch.zeros(proprio_dim))

    @property
    def action_dim(self) -> int:
        return self.action_scale.numel()

    @property
    def proprio_dim(self) -> int:
        return self.proprio_scale.numel()

    @classmethod
    def fit(cls, actions: Tensor, proprio: Tensor, eps: float = 1e-4) -> Normalizer:
        """Fit min-max statistics from demo steps: actions [N, A], proprio [N, P].

        Dimensions whose range is below ``eps`` (e.g. an unused gripper channel) are centred
        on 0 without scaling, so they never divide by zero.
        """
        for name, value in (("actions", actions), ("proprio", proprio)):
            if value.ndim != 2 or value.shape[0] == 0:
                raise DatasetError(
                    f"{name} must be a non-empty [N, D] tensor, got {tuple(value.shape)}"
                )
            if not torch.isfinite(value).all():
                raise DatasetError(f"{name} contains NaN or inf; cannot fit the normalizer")
        norm = cls(actions.shape[1], proprio.shape[1])
        a_scale, a_offset = _affine(actions.amin(0).float(), actions.amax(0).float(), eps)
        p_scale, p_offset = _affine(proprio.amin(0).float(), proprio.amax(0).float(), eps)
        norm.action_scale.copy_(a_scale)
        norm.action_offset.copy_(a_offset)
        norm.proprio_scale.copy_(p_scale)
        norm.proprio_offset.copy_(p_offset)
        return norm

    def normalize_action(self, action: Tensor) -> Tensor:
        """[..., A] physical units -> [-1, 1]."""
        return action * self.action_scale + self.action_offset

    def unnormalize_action(self, action: Tensor) -> Tensor:
        """[..., A] in [-1, 1] -> physical units."""
        return (action - self.action_offset) / self.action_scale

    def normalize_proprio(self, proprio: Tensor) -> Tensor:
        """[..., P] physical units -> [-1, 1]."""
        return proprio * self.proprio_scale + self.proprio_offset

    def unnormalize_proprio(self, proprio: Tensor) -> Tensor:
        """[..., P] in [-1, 1] -> physical units."""
        return (proprio - self.proprio_offset) / self.proprio_scale

    @staticmethod
    def normalize_image(image: Tensor) -> Tensor:
        """uint8 [..., 3, h, w] in [0, 255] -> float32 in [-1, 1]; the only image scaling."""
        if image.dtype != torch.uint8:
            # Refusing floats is what guarantees images are never scaled twice.
            raise PolicyInputError(f"images must be uint8 in [0, 255], got dtype {image.dtype}")
        return image.float().mul_(2.0 / 255.0).sub_(1.0)
