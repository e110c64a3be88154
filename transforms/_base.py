"""Shared plumbing of mmil's image transforms: key pairing, routing and input checks.

TorchRL calls ``_call`` from ``env.step``/``env.reset`` but ``forward`` from replay buffers and
direct use; image transforms here behave the same in all three, so ``forward`` and ``_reset``
both route to ``_call`` once, in this base class.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from mmil.errors import ConfigError, TransformInputError, check_choice
from mmil.keys import CAMERAS, mask_key, rgb_key

_MASK_LEAF = mask_key("cam")[-1]
#: ``region`` choices of :class:`MaskedImageTransform`: the pixels it rewrites.
REGIONS: tuple[str, ...] = ("background", "task")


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


def check_fill(owner: str, fill: Sequence[int]) -> tuple[int, int, int]:
    """``fill`` as an RGB tuple, or a :class:`~mmil.errors.ConfigError` naming ``owner``.

    Examples:
        >>> check_fill("MaskedFill", [0, 0, 0])
        (0, 0, 0)
        >>> check_fill("MaskedFill", (0, 0, 256))
        Traceback (most recent call last):
        ...
        mmil.errors.ConfigError: MaskedFill: fill=(0, 0, 256) must be three integers in [0, 255] (an RGB colour)
    """
    fill = tuple(fill)
    if len(fill) != 3 or not all(
        isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 255 for v in fill
    ):
        raise ConfigError(
            f"{owner}: fill={fill!r} must be three integers in [0, 255] (an RGB colour)"
        )
    return fill  # type: ignore[return-value]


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


def kept_mask(
    td: TensorDictBase,
    image_key: NestedKey,
    mask_key: NestedKey,
    keep_key: NestedKey | None = None,
    owner: str = "FractalPixMix",
    region: str = "background",
) -> torch.Tensor:
    """The pixels a masked transform leaves as recorded in image ``image_key`` of ``td``: its
    task mask, united with the bool mask at ``keep_key`` when given (the robot's own pixels,
    ``mmil.keys.robot_mask_key``, for ``--aug-keep-robot``). Online
    (:class:`MaskedImageTransform` with ``keep_keys``) and offline (the augmented copies of
    :mod:`mmil.trainers.augmentation`) both take their mask from here. With ``region="task"``
    (:data:`REGIONS`) the task pixels are the ones rewritten: what is kept is everything
    outside the task mask, united with the keep mask.

    Raises:
        TransformInputError: a key is missing, or a mask does not fit the image.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"rgb": torch.zeros(3, 2, 2, dtype=torch.uint8),
        ...                  "mask": torch.tensor([[[True, False], [False, False]]]),
        ...                  "robot": torch.tensor([[[False, False], [False, True]]])}, [])
        >>> kept_mask(td, "rgb", "mask", "robot").sum().item()
        2
    """
    image = get_checked(td, image_key, "image", owner)
    mask = get_checked(td, mask_key, "mask", owner)
    check_image_and_mask(image, mask, image_key, mask_key, owner)
    if region == "task":  # the task pixels are the ones rewritten
        mask = ~mask
    if keep_key is None:
        return mask
    keep = get_checked(td, keep_key, "mask", owner)
    check_image_and_mask(image, keep, image_key, keep_key, owner)
    return mask | keep


class MaskedImageTransform(ImageTransform):
    """Base of transforms that rewrite the non-task pixels of RGB camera images: the keys (an
    out key, a mask key and optionally a keep key per image key), the random generator, and
    which images of a batch form one sample (``sample_dims``: the frames of a window share
    their sample's draws).

    Args:
        in_keys: Image keys (uint8 [..., 3, H, W]); default the RGB keys of both cameras.
        out_keys: Where to write; default ``in_keys``.
        mask_keys: Mask key per image key (bool [..., 1, H, W], True = task-related, kept);
            default the sibling ``mask`` key (``mmil.keys``).
        keep_keys: Optional second bool mask per image key whose True pixels are kept too
            (:func:`kept_mask`), e.g. the robot's own pixels.
        seed: Seed of the generator (ignored if ``generator`` is given).
        generator: CPU generator of the random draws.
        sample_dims: Leading dims that index independent samples; None: every image is one.
        region: Which pixels are rewritten (:data:`REGIONS`): ``background`` (default), those
            outside the task mask; ``task``, those inside it (everything else, and the keep
            mask's pixels, kept): an appearance change of the task objects themselves.
    """

    def __init__(
        self,
        in_keys: Sequence[NestedKey] | None,
        out_keys: Sequence[NestedKey] | None,
        mask_keys: Sequence[NestedKey] | None,
        keep_keys: Sequence[NestedKey] | None,
        *,
        seed: int | None,
        generator: torch.Generator | None,
        sample_dims: int | None,
        region: str = "background",
    ) -> None:
        owner = type(self).__name__
        check_choice(f"{owner} region", region, REGIONS)
        in_keys = list(in_keys) if in_keys is not None else default_image_keys(CAMERAS)
        out_keys = list(out_keys) if out_keys is not None else list(in_keys)
        mask_keys = (
            list(mask_keys) if mask_keys is not None else [sibling_mask_key(k) for k in in_keys]
        )
        keep_keys = list(keep_keys) if keep_keys is not None else []
        per_key = len(in_keys) == len(out_keys) == len(mask_keys)
        if not per_key or len(keep_keys) not in (0, len(in_keys)):
            raise ConfigError(
                f"{owner} needs one out key and one mask key (and none or one keep key) per "
                f"in key; got {len(in_keys)} in_keys, {len(out_keys)} out_keys, "
                f"{len(mask_keys)} mask_keys, {len(keep_keys)} keep_keys"
            )
        if sample_dims is not None and sample_dims < 0:
            raise ConfigError(f"{owner}: sample_dims must be >= 0 or None, got {sample_dims}")
        if generator is not None and generator.device.type != "cpu":
            raise ConfigError(f"{owner}: generator must be on cpu, got {generator.device}")
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.mask_keys, self.keep_keys = mask_keys, keep_keys
        self.sample_dims, self.region = sample_dims, region
        self.generator = make_generator(seed, generator)

    def masked_images(self, td: TensorDictBase):
        """Per image key: (out key, image, kept mask), with the inputs checked."""
        owner = type(self).__name__
        keep_keys = self.keep_keys or [None] * len(self.in_keys)
        for in_key, out_key, m_key, keep_key in zip(
            self.in_keys, self.out_keys, self.mask_keys, keep_keys
        ):
            mask = kept_mask(td, in_key, m_key, keep_key, owner, self.region)
            image = td.get(in_key)
            if image.shape[-3] != 3:
                raise TransformInputError(
                    f"{owner}: image {in_key!r} has {image.shape[-3]} channels; expected 3 (RGB)"
                )
            yield out_key, image, mask

    def sample_layout(self, lead: torch.Size) -> tuple[int, int]:
        """(samples, frames per sample) of a batch of images with dims ``lead``: consecutive
        images of one sample share its draws."""
        images = int(np.prod(lead, dtype=np.int64))
        if self.sample_dims is None:
            return images, 1
        if len(lead) < self.sample_dims:
            raise TransformInputError(
                f"{type(self).__name__}: image batch dims {list(lead)} have fewer than "
                f"sample_dims={self.sample_dims} dims"
            )
        frames = int(np.prod(lead[self.sample_dims :], dtype=np.int64))
        return (images // frames if frames else 0), frames
