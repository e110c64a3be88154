"""Crops for training windows: a random crop shared across time and between image and mask keys.

TorchRL provides ``CenterCrop`` (evaluation: it slices the last two dims, so it already works on
``[..., T, C, H, W]`` and on bool masks) and ``Crop`` at a fixed offset, but its only random crop
(``RandomCropTensorDict``) cuts sub-trajectories along time. The Diffusion Policy recipe (random
288x216 crop of 320x240 in training, centre crop at evaluation) needs one random spatial offset
per sample that is the same for every time step of its window and for every key of a camera, so
that a mask still covers its image. That is :class:`RandomCrop`; evaluation uses TorchRL's
``CenterCrop`` through :func:`make_center_crop`, which exists only to pin the argument order:
TorchRL 0.14.1 documents ``CenterCrop(w, h)`` but passes ``[w, h]`` to torchvision's
``center_crop``, whose size is ``(height, width)``, so the first argument is the height.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import CenterCrop

from mmil.errors import ConfigError, TransformInputError

from ._base import ImageTransform, get_checked, make_generator

__all__ = ["RandomCrop", "make_center_crop"]


def make_center_crop(
    height: int,
    width: int,
    in_keys: Sequence[NestedKey],
    out_keys: Sequence[NestedKey] | None = None,
) -> CenterCrop:
    """TorchRL's ``CenterCrop`` producing ``height x width`` crops of ``in_keys`` (evaluation).

    Examples:
        >>> t = make_center_crop(216, 288, in_keys=[("observation", "head", "rgb")])
        >>> t._apply_transform(torch.zeros(3, 240, 320)).shape
        torch.Size([3, 216, 288])
    """
    if height < 1 or width < 1:
        raise ConfigError(f"make_center_crop: height={height}, width={width}; need both >= 1")
    return CenterCrop(height, width, in_keys=list(in_keys), out_keys=list(out_keys or in_keys))


class RandomCrop(ImageTransform):
    """Crop ``height x width`` at a random offset per sample, shared across time and keys.

    Every key in ``in_keys`` (images and masks alike, ``[*batch, ..., C, H, W]``) of one sample
    is cut at the same relative position: the offset is ``floor(u * (H - height + 1))`` with one
    ``u`` per sample, so keys of the same size get exactly the same window. The first
    ``sample_dims`` batch dims index independent samples; all dims after them (e.g. the
    observation-window time dim) share the sample's offset.

    Args:
        height: Crop height.
        width: Crop width.
        in_keys: Keys to crop (e.g. both cameras' rgb and mask keys).
        out_keys: Where to write (default: in place).
        sample_dims: Leading dims that index independent samples.
        seed: Seed of the offset generator (None: random).
        generator: CPU generator (overrides ``seed``).

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"rgb": torch.zeros(4, 2, 3, 10, 12, dtype=torch.uint8),
        ...                  "mask": torch.zeros(4, 2, 1, 10, 12, dtype=torch.bool)}, [4])
        >>> RandomCrop(8, 9, in_keys=["rgb", "mask"], seed=0)(td)["rgb"].shape
        torch.Size([4, 2, 3, 8, 9])
    """

    def __init__(
        self,
        height: int,
        width: int,
        in_keys: Sequence[NestedKey],
        out_keys: Sequence[NestedKey] | None = None,
        *,
        sample_dims: int = 1,
        seed: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        if height < 1 or width < 1 or sample_dims < 0:
            raise ConfigError(
                f"RandomCrop: height={height}, width={width}, sample_dims={sample_dims}; "
                "need height, width >= 1 and sample_dims >= 0"
            )
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys or in_keys))
        self.height, self.width, self.sample_dims = height, width, sample_dims
        self.generator = make_generator(seed, generator)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        owner = type(self).__name__
        batch = next_tensordict.batch_size[: self.sample_dims]
        n = batch.numel()
        u = torch.rand(n, 2, generator=self.generator)
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            value = get_checked(next_tensordict, in_key, "image", owner)
            next_tensordict.set(out_key, self._crop(value, u, in_key))
        return next_tensordict

    def _crop(self, value: torch.Tensor, u: torch.Tensor, key: NestedKey) -> torch.Tensor:
        h, w = value.shape[-2:]
        if value.ndim < self.sample_dims + 2 or h < self.height or w < self.width:
            raise TransformInputError(
                f"RandomCrop: {key!r} has shape {tuple(value.shape)}; expected "
                f"[{self.sample_dims} sample dims, ..., H >= {self.height}, W >= {self.width}]"
            )
        top = (u[:, 0] * (h - self.height + 1)).long().tolist()
        left = (u[:, 1] * (w - self.width + 1)).long().tolist()
        flat = value.reshape(len(top), *value.shape[self.sample_dims :])
        out = flat.new_empty((*flat.shape[:-2], self.height, self.width))
        # One slice copy per sample: cheaper and clearer than building gather indices.
        for i, (t, s) in enumerate(zip(top, left)):
            out[i] = flat[i, ..., t : t + self.height, s : s + self.width]
        return out.view(*value.shape[:-2], self.height, self.width)

    def transform_observation_spec(self, observation_spec):
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            if in_key not in observation_spec.keys(True, True):
                continue
            spec = observation_spec[in_key].clone()
            space = spec.space
            # Bounds are per pixel: cutting them like the data keeps the spec's box exact enough
            # (every pixel of an image spec has the same bounds).
            if hasattr(space, "low"):
                space.low = space.low[..., : self.height, : self.width].clone()
                space.high = space.high[..., : self.height, : self.width].clone()
            spec.shape = (*spec.shape[:-2], self.height, self.width)
            observation_spec[out_key] = spec
        return observation_spec
