"""Sample-time transforms of training batches, and the disk caches they need.

For ``--aug none`` a batch is only randomly cropped. For ``--aug fractal`` the non-task pixels
(masks from :func:`mmil.transforms.compute_masks`, cached beside the demos) are replaced by fractal
PixMix, either

- ``online``: :class:`mmil.transforms.FractalPixMix` on every sampled batch (fresh textures each
  time; the masks are gathered with the images), or
- ``offline``: ``aug_copies`` augmented copies of every frame written once beside the demos
  (:mod:`mmil.transforms.augmented_dataset`), and a cheap picker choosing the original or one of
  the copies per sample at sample time (the paper's "augmented dataset"; the CPU default).

The random crop (:class:`mmil.transforms.RandomCrop`) uses one offset for all time steps of a
window, like the DP reference; online it runs before PixMix (images and masks together, so
PixMix touches fewer pixels), offline after the picker.
"""

from __future__ import annotations

import logging
from pathlib import Path

from mmil.trainers.config import TrainConfig
from tensordict import NestedKey
from torchrl.envs import Transform

from mmil import keys
from mmil.errors import ConfigError

_log = logging.getLogger(__name__)
#: Folder beside the demos where the fractal bank is cached.
FRACTAL_CACHE = "fractals"


def prepare_augmentation(
    dataset_dir: Path, cfg: TrainConfig, *, build: bool, seed: int | None = None
) -> tuple[list, list[NestedKey], list[Transform]]:
    """Build (``build=True``, rank 0) or open the caches; return what the buffer needs.

    Returns:
        ``(sources, extra_obs_keys, transforms)``: step tables aligned with the demos (masks,
        augmented copies), the keys to gather from them at the observation steps, and the
        sample-time transforms in order.
    """
    from mmil.transforms.crop import RandomCrop
    from mmil.transforms.mask_cache import compute_masks, load_masks
    from mmil.transforms.pixmix import FractalPixMix

    seed = cfg.seed if seed is None else seed
    image_keys = [keys.rgb_key(cam) for cam in cfg.views]
    h, w = cfg.crop_size
    if cfg.aug == "none":
        return [], [], [RandomCrop(h, w, in_keys=image_keys, seed=seed)]
    masks_dir = compute_masks(dataset_dir, cameras=cfg.views, progress=cfg.progress and build)
    masks = load_masks(masks_dir)
    mask_keys = [keys.mask_key(cam) for cam in cfg.views]
    if cfg.aug_mode == "online":
        # Crop first (images and masks at one offset): PixMix then works on fewer pixels.
        crop = RandomCrop(h, w, in_keys=image_keys + mask_keys, seed=seed)
        pixmix = FractalPixMix(
            in_keys=image_keys,
            mask_keys=mask_keys,
            num_fractals=cfg.num_fractals,
            cache_dir=str(Path(dataset_dir) / FRACTAL_CACHE),
            seed=seed + 1,
        )
        return [masks], mask_keys, [crop, pixmix]
    try:
        from mmil.transforms import augmented_dataset
    except ImportError as exc:
        raise ConfigError(
            "aug mode 'offline' needs mmil.transforms.augmented_dataset, which this install "
            f"lacks ({exc}). Valid choices here: online"
        ) from exc
    copies_dir = augmented_dataset.compute_augmented_copies(
        dataset_dir, masks_dir, copies=cfg.aug_copies, cameras=cfg.views, seed=cfg.seed,
        progress=cfg.progress and build,
    )  # fmt: skip
    copies = augmented_dataset.load_augmented_copies(copies_dir)
    picker = augmented_dataset.AugmentedCopyPicker(in_keys=image_keys, seed=seed)
    crop = RandomCrop(h, w, in_keys=image_keys, seed=seed + 1)
    return [copies], list(picker.copy_keys), [picker, crop]
