"""Sample-time transforms of training batches, and the disk caches they need.

For ``--aug none`` a batch is only randomly cropped. For ``--aug fractal`` the non-task pixels
(masks from :func:`mmil.transforms.compute_masks`, cached beside the demos) are replaced by fractal
PixMix, either

- ``online``: :class:`mmil.transforms.FractalPixMix` on every sampled batch (fresh textures each
  time; the masks are gathered with the images), or
- ``offline``: ``aug_copies`` augmented copies of every frame written once beside the demos
  (:func:`mmil.transforms.augment.augmented_dataset.augment_dataset`, cached under
  ``DIR/augmented/``), and :class:`~mmil.transforms.augment.augmented_dataset.SampleAugmentedCopy`
  choosing the original or one of the copies per sample at sample time (the paper's
  "augmented dataset").

For ``--aug mask`` (beyond the paper) every pixel outside the task masks and the robot's own
pixels is set to one fixed colour (:class:`mmil.transforms.MaskedFill`) after the crop; the
rollouts of such a run are masked the same way, from masks tracked online
(:mod:`mmil.evaluation.input_masks`), so the policy never sees a background. With
``aug_object_p > 0`` the task pixels themselves are fractal-PixMixed first
(:class:`mmil.transforms.FractalPixMix` with ``region="task"``).

With ``aug_colour_p > 0`` (online only, beyond the paper) a
:class:`mmil.transforms.MaskedColourShift` follows PixMix on the same masks.

The random crop (:class:`mmil.transforms.RandomCrop`) uses one offset for all time steps of a
window, like the DP reference; online it runs before PixMix (images and masks together, so
PixMix touches fewer pixels), offline after the picker.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import NamedTuple

from tensordict import NestedKey, TensorDictBase
from torchrl.envs import Transform

from mmil import keys
from mmil.config.train_config import TrainConfig
from mmil.data import DemoDataset

_log = logging.getLogger(__name__)
#: Folder beside the demos where the fractal bank is cached.
FRACTAL_CACHE = "fractals"
#: Folder beside the demos holding the offline augmented copies (one subfolder per setting).
AUGMENTED_DIR = "augmented"


class Augmentation(NamedTuple):
    """What the replay buffer needs for the sample-time transforms of one run.

    Attributes:
        sources: step tables aligned with the demos (masks, augmented copies).
        extra_obs_keys: the keys to gather from them at the observation steps.
        transforms: the sample-time transforms, in order.
    """

    sources: list[TensorDictBase]
    extra_obs_keys: list[NestedKey]
    transforms: list[Transform]


def prepare_augmentation(
    demos: DemoDataset, cfg: TrainConfig, *, build: bool, seed: int | None = None
) -> Augmentation:
    """Build (``build=True``, rank 0) or open the caches beside ``demos``; return what the
    buffer needs. ``demos`` is the loaded dataset (:func:`mmil.data.load_demos`); it is not
    loaded again."""
    from mmil.transforms.crop import RandomCrop
    from mmil.transforms.masks.mask_cache import compute_masks, load_masks
    from mmil.transforms.masks.selection import make_detector, make_tracker

    seed = cfg.seed if seed is None else seed
    image_keys = [keys.rgb_key(cam) for cam in cfg.views]
    h, w = cfg.crop_size
    if cfg.augment.kind == "none":
        return Augmentation([], [], [RandomCrop(h, w, in_keys=image_keys, seed=seed)])
    dataset_dir = Path(demos.directory)
    masks_dir = compute_masks(
        demos,
        detector=make_detector(cfg.augment.detector, demos.meta.task),
        tracker=make_tracker(cfg.augment.tracker),
        cameras=cfg.views,
        progress=cfg.runtime.progress and build,
    )
    masks = load_masks(masks_dir)
    if cfg.augment.kind == "mask":
        return masked_fill_augmentation(demos, cfg, masks, seed)
    mask_keys = [keys.mask_key(cam) for cam in cfg.views]
    # The robot masks are recorded with the demos (gathered from them like the images).
    robot_keys = [keys.robot_mask_key(cam) for cam in cfg.views] if cfg.augment.keep_robot else []
    if cfg.augment.mode == "online":
        # Crop first (images and masks at one offset): PixMix then works on fewer pixels.
        crop = RandomCrop(h, w, in_keys=image_keys + mask_keys + robot_keys, seed=seed)
        # Batches are [B, To, ...]: one plan per window when the frames share it.
        pixmix = _pixmix(
            dataset_dir, cfg, seed + 1, in_keys=image_keys, mask_keys=mask_keys,
            keep_keys=robot_keys or None, sample_dims=1 if cfg.augment.same_window else None,
        )  # fmt: skip
        shift = []
        if cfg.augment.colour_p > 0:
            from mmil.transforms.augment.colour_shift import MaskedColourShift

            shift = [
                MaskedColourShift(
                    in_keys=image_keys, mask_keys=mask_keys, keep_keys=robot_keys or None,
                    p=cfg.augment.colour_p, seed=seed + 2,
                    sample_dims=1 if cfg.augment.same_window else None,
                )
            ]  # fmt: skip
        return Augmentation([masks], mask_keys + robot_keys, [crop, pixmix, *shift])
    from mmil.transforms.augment.augmented_dataset import (
        SampleAugmentedCopy,
        augment_dataset,
        load_augmented,
    )

    steps = demos.buffer.storage.get(slice(0, len(masks)))
    name = (
        f"{masks_dir.name}-k{cfg.augment.copies}-f{cfg.augment.num_fractals}-s{cfg.seed}-{'+'.join(cfg.views)}"
        f"-p{cfg.augment.p:g}{'-robot' if robot_keys else ''}"
    )
    copies_dir = Path(dataset_dir) / AUGMENTED_DIR / name
    if build and not copies_dir.exists():
        from mmil.transforms import kept_mask

        source = steps.select(*image_keys, *robot_keys).clone(False)
        source.update(masks.select(*mask_keys))
        for image_key, mask_key, robot_key in zip(image_keys, mask_keys, robot_keys):
            # The copies keep what the online PixMix keeps (FractalPixMix keep_keys).
            source.set(
                mask_key, kept_mask(source, image_key, mask_key, robot_key, "offline PixMix")
            )
        source = source.exclude(*robot_keys)
        augment_dataset(
            source, cfg.augment.copies, cameras=cfg.views, pixmix=_pixmix(dataset_dir, cfg, cfg.seed),
            directory=copies_dir, progress=cfg.runtime.progress,
        )  # fmt: skip
    copies = load_augmented(copies_dir, len(masks)).storage.get(slice(0, len(masks)))
    copy_keys = [keys.rgb_aug_key(cam) for cam in cfg.views]
    picker = SampleAugmentedCopy(cameras=cfg.views, seed=seed + 1)
    crop = RandomCrop(h, w, in_keys=image_keys, seed=seed)
    return Augmentation([copies.select(*copy_keys)], copy_keys, [picker, crop])


def masked_fill_augmentation(
    demos: DemoDataset, cfg: TrainConfig, masks: TensorDictBase, seed: int
) -> Augmentation:
    """``--aug mask``'s sample-time path: the crop, then every pixel outside the task ``masks``
    (and the robot's own pixels, where ``demos`` record them) set to one colour; only
    ``demos.buffer.storage`` is read."""
    from mmil.transforms.augment.masked_fill import MaskedFill
    from mmil.transforms.crop import RandomCrop

    image_keys = [keys.rgb_key(cam) for cam in cfg.views]
    mask_keys = [keys.mask_key(cam) for cam in cfg.views]
    h, w = cfg.crop_size
    # The policy must still see its own arm and gripper: their pixels are kept wherever the
    # dataset records them (a recording of another robot may not; its masks then keep the
    # task objects only, as its rollouts' will).
    stored = set(demos.buffer.storage.get(0).keys(True, True))
    robot_keys = [k for k in map(keys.robot_mask_key, cfg.views) if k in stored]
    if len(robot_keys) < len(cfg.views):
        _log.warning("--aug mask: the dataset records no robot mask for some camera; only "
                     "the task masks are kept there")  # fmt: skip
        robot_keys = []
    crop = RandomCrop(h, w, in_keys=image_keys + mask_keys + robot_keys, seed=seed)
    fill = MaskedFill(in_keys=image_keys, mask_keys=mask_keys, keep_keys=robot_keys or None)
    surface = []
    if cfg.augment.object_p > 0:
        # The task objects under a new surface, one plan per window (a camera sees one surface).
        surface = [
            _pixmix(
                Path(demos.directory), cfg, seed + 3, p=cfg.augment.object_p, in_keys=image_keys,
                mask_keys=mask_keys, keep_keys=robot_keys or None, region="task", sample_dims=1,
            )
        ]  # fmt: skip
    return Augmentation([masks], mask_keys + robot_keys, [crop, *surface, fill])


def _pixmix(
    dataset_dir: Path, cfg: TrainConfig, seed: int, p: float | None = None, **kwargs
) -> Transform:
    from mmil.transforms.augment.pixmix import FractalPixMix

    return FractalPixMix(
        p=cfg.augment.p if p is None else p,
        num_fractals=cfg.augment.num_fractals,
        cache_dir=str(Path(dataset_dir) / FRACTAL_CACHE),
        seed=seed,
        **kwargs,
    )
