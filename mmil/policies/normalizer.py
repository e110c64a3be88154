"""Min-max normalisation of actions and proprioception to [-1, 1], and of uint8 images.

The statistics are buffers, so they travel inside the policy's ``state_dict`` and a loaded policy
normalises exactly as the trained one did.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from mmil.errors import DatasetError, PolicyInputError
from mmil.keys import ACTION_DIM


def _pinned_affine(low: Tensor, high: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Scale and offset mapping [low, high] to [-1, 1]; a constant dim maps to 0 and decodes to
    its value whatever the model says.

    A constant dim's scale is ``2 / eps``, so a normalized output anywhere in [-1, 1] maps back
    to within ``eps / 2`` of the constant. With a unit scale (what this project used before, and
    what the Diffusion Policy reference's normalizer does) the place policy, whose demos never
    rotate the hand, sampled 0.04-0.25 rad of hand rotation per step: the arm rolled out of
    every demo's range within one chunk and the policy dropped the banana (0/30 ID).
    """
    span = high - low
    constant = span < eps
    scale = torch.where(constant, torch.full_like(span, 2.0 / eps), 2.0 / span.clamp(min=eps))
    offset = torch.where(constant, -scale * (high + low) / 2, -1.0 - scale * low)
    return scale, offset


def _floored_affine(low: Tensor, high: Tensor, min_span: float) -> tuple[Tensor, Tensor]:
    """Map [centre - s/2, centre + s/2] to [-1, 1] with ``s = max(high - low, min_span)``."""
    span = (high - low).clamp(min=min_span)
    scale = 2.0 / span
    offset = -scale * (high + low) / 2
    return scale, offset


#: Smallest proprio range the normalizer scales to [-1, 1] (m, rad, m/s: the proprio's units).
PROPRIO_MIN_SPAN = 0.05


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
    def fit(
        cls,
        actions: Tensor,
        proprio: Tensor,
        eps: float = 1e-4,
        proprio_min_span: float = PROPRIO_MIN_SPAN,
    ) -> Normalizer:
        """Fit min-max statistics from demo steps: actions [N, A], proprio [N, P].

        An action dimension whose range is below ``eps`` (e.g. the hand rotation of demos that
        never turn it) maps to 0 and decodes to its constant, whatever the model samples. A
        proprio dimension is scaled as if its range were at least ``proprio_min_span``, so a
        joint the demos barely moved is not magnified into huge inputs by the drift a rollout
        adds (the place demos' arm roll spans 6 mrad: min-max alone turned a 0.5 rad roll into
        a normalized value of 160).
        """
        for name, value in (("actions", actions), ("proprio", proprio)):
            if value.ndim != 2 or value.shape[0] == 0:
                raise DatasetError(
                    f"{name} must be a non-empty [N, D] tensor, got {tuple(value.shape)}"
                )
            if not torch.isfinite(value).all():
                raise DatasetError(f"{name} contains NaN or inf; cannot fit the normalizer")
        norm = cls(actions.shape[1], proprio.shape[1])
        if not (eps > 0 and proprio_min_span > 0):
            raise DatasetError(
                f"eps and proprio_min_span must be > 0, got {eps}, {proprio_min_span}"
            )
        a_scale, a_offset = _pinned_affine(actions.amin(0).float(), actions.amax(0).float(), eps)
        p_scale, p_offset = _floored_affine(
            proprio.amin(0).float(), proprio.amax(0).float(), proprio_min_span
        )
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
