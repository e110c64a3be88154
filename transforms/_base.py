"""Shared plumbing of mmil's image transforms: key pairing, routing and input checks.

TorchRL calls ``_call`` from ``env.step``/``env.reset`` but ``forward`` from replay buffers and
direct use; image transforms here behave the same in all three, so ``forward`` and ``_reset``
both route to ``_call`` once, in this base class.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from mmil.errors import TransformInputError
from mmil.keys import mask_key, rgb_key

_MASK_LEAF = mask_key("cam")[-1]


def make_generator(seed: int | None, generator: torch.Generator | None = None) -> torch.Generator:
    """The transform's random stream: ``generator`` if given, else a new one seeded by ``seed``
    (fresh OS entropy when ``seed`` is None)."""
    if generator is not None:
        return generator
    generator = torch.Generator()
    if seed is None:
        generator.seed()
    else:
        generator.manual_seed(seed)
    return generator


def as_key_tuple(key: NestedKey) -> tuple[str, ...]:
    """A nested key as a tuple (``"rgb"`` -> ``("rgb",)``)."""
    return (key,) if isinstance(key, str) else tuple(key)


def sibling_mask_key(image_key: NestedKey) -> NestedKey:
    """The mask key beside an image key: ``("observation", cam, "rgb")`` -> ``(..., "mask")``."""
    key = as_key_tuple(image_key)
    sibling = (*key[:-1], _MASK_LEAF)
    return sibling[0] if len(sibling) == 1 else sibling


def default_image_keys(cameras: Sequence[str]) -> list[NestedKey]:
    """The RGB keys of ``cameras``."""
    return [rgb_key(cam) for cam in cameras]


def get_checked(td: TensorDictBase, key: NestedKey, what: str, owner: str) -> torch.Tensor:
    """``td[key]`` or a :class:`TransformInputError` naming the key and the keys present."""
    value = td.get(key, None)
    if value is None:
        present = ", ".join(str(k) for k in td.keys(True, True))
        raise TransformInputError(
            f"{owner}: {what} key {key!r} is missing. Present keys: {present}"
        )
    return value


def check_image_and_mask(
    image: torch.Tensor, mask: torch.Tensor, image_key: NestedKey, mask_key_: NestedKey, owner: str
) -> None:
    """Require a uint8 image [..., C, H, W] and a bool mask [..., 1, H, W] with the same batch."""
    if image.dtype != torch.uint8 or image.ndim < 3:
        raise TransformInputError(
            f"{owner}: image {image_key!r} has dtype {image.dtype} and shape "
            f"{tuple(image.shape)}; expected uint8 [..., C, H, W]"
        )
    expected = (*image.shape[:-3], 1, *image.shape[-2:])
    if tuple(mask.shape) != expected or mask.dtype != torch.bool:
        raise TransformInputError(
            f"{owner}: mask {mask_key_!r} has dtype {mask.dtype} and shape {tuple(mask.shape)}; "
            f"expected bool {expected} to match image {image_key!r} of shape {tuple(image.shape)}"
        )


class ImageTransform(Transform):
    """Base of transforms that treat env outputs and sampled batches alike.

    Its observation spec is that of a shape-preserving transform: an out key other than its in
    key gets a copy of the in key's spec (transforms that change shapes override it)."""

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            if out_key != in_key and in_key in observation_spec.keys(True, True):
                observation_spec[out_key] = observation_spec[in_key].clone()
        return observation_spec
