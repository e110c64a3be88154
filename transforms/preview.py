"""Look at what the policy is trained on: camera images, tracked task masks and PixMix output.

Usage::

    python -m mmil.preview --task pick_bottle_from_shelf --variant id --seed 0 --out preview.png

Rolls the scripted expert out for one episode, tracks the task-region masks with the default
:class:`mmil.transforms.MaskTracker` (colour-prompt detection at t=0, no privileged data), applies
:class:`mmil.transforms.FractalPixMix` to the non-task pixels, and writes a PNG grid: one row per
chosen step; per camera the image, the tracked mask (green) over the image with the simulator's
ground-truth outline (magenta, for reference only), and the augmented image (with
``--colour-p``, also colour-shifted by :class:`mmil.transforms.MaskedColourShift`, as training
with ``--aug-colour-p``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from tensordict import TensorDictBase

from mmil.core.atomic import atomic_write_png, ensure_writable_file
from mmil.core.locks import output_lock
from mmil.errors import ConfigError
from mmil.keys import (
    ACTION,
    CAMERAS,
    NEXT,
    OBSERVATION,
    gt_mask_key,
    mask_key,
    rgb_key,
    stored_cameras,
)

COLUMNS = ("image", "mask (green) / gt outline", "FractalPixMix")


def expert_episode(
    task: str, variant: str = "id", seed: int = 0, image_size: Sequence[int] = (96, 128)
) -> TensorDictBase:
    """Observations of one scripted-expert episode (batch ``[T]``)."""
    from mmil.envs import make_env
    from mmil.envs.experts import make_expert

    env = make_env(task, variant, seed=seed, image_size=tuple(image_size))
    expert = make_expert(task)
    td = env.reset()
    expert.reset(env)
    steps = []
    for _ in range(int(env.base_env.max_steps)):
        steps.append(td.select(OBSERVATION))
        td = env.step(td.set(ACTION, expert.act(env, td)))[NEXT]
        if td["done"].any():
            break
    env.close()
    return torch.stack(steps)


def _cell(image: np.ndarray, scale: int) -> np.ndarray:
    return cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _overlay(rgb: np.ndarray, mask: np.ndarray, gt: np.ndarray | None) -> np.ndarray:
    out = rgb.copy()
    out[mask] = (0.45 * out[mask] + 0.55 * np.array([0, 255, 0])).astype(np.uint8)
    if gt is not None:
        edge = gt & ~cv2.erode(gt.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        out[edge] = (255, 0, 255)
    return out


def preview_grid(episode: TensorDictBase, steps: Sequence[int], scale: int = 2) -> np.ndarray:
    """RGB uint8 grid of ``steps`` of an episode that already carries masks and augmented images.

    The augmented image is expected under ``("augmented", cam)``; one column group per camera of
    the episode.
    """
    cameras = stored_cameras(episode.keys(include_nested=True))
    rows = []
    header = []
    for cam in cameras:
        for title in COLUMNS:
            h, w = episode.get(rgb_key(cam)).shape[-2:]
            label = np.full((18, w * scale, 3), 255, np.uint8)
            cv2.putText(label, f"{cam}: {title}", (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, 0, 1)
            header.append(label)
    rows.append(np.concatenate(header, 1))
    for t in steps:
        cells = []
        for cam in cameras:
            rgb = episode.get(rgb_key(cam))[t].permute(1, 2, 0).numpy()
            mask = episode.get(mask_key(cam))[t, 0].numpy()
            gt = episode.get(gt_mask_key(cam), None)
            gt = None if gt is None else gt[t, 0].numpy()
            augmented = episode.get(("augmented", cam))[t].permute(1, 2, 0).numpy()
            cells += [
                _cell(rgb, scale),
                _cell(_overlay(rgb, mask, gt), scale),
                _cell(augmented, scale),
            ]
        row = np.concatenate(cells, 1)
        cv2.putText(row, f"t={t}", (3, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1)
        rows.append(row)
    return np.concatenate(rows, 0)


def preview(
    task: str,
    variant: str = "id",
    *,
    seed: int = 0,
    steps: Sequence[int] | None = None,
    image_size: Sequence[int] = (96, 128),
    scale: int = 2,
    out: Path = Path("preview.png"),
    detector: str = "color",
    tracker: str = "flow",
    colour_p: float = 0.0,
) -> tuple[Path, list[int], int]:
    """Write the preview PNG of one expert episode; returns (path, steps shown, episode length).

    Raises:
        UnknownTaskError, UnknownVariantError: listing the valid names.
        ConfigError: a negative seed, a scale below 1, a step outside the episode, a colour
            probability outside [0, 1], or a bad detector / tracker spec
            (``mmil.transforms.masks.selection``).
        OutputPathError: ``out`` cannot be written (checked before the rollout).
    """
    from mmil.envs.variants import get_variant
    from mmil.transforms import FractalPixMix, MaskedColourShift, MaskTracker
    from mmil.transforms.masks.selection import make_detector, make_tracker

    get_variant(task, variant)  # validates both names
    chosen_detector, chosen_tracker = make_detector(detector, task), make_tracker(tracker)
    if seed < 0 or scale < 1:
        raise ConfigError(f"need --seed >= 0 and --scale >= 1, got {seed}, {scale}")
    if steps is not None and min(steps) < 0:
        raise ConfigError(f"--steps must be >= 0, got {list(steps)}")
    augmented = [("augmented", c) for c in CAMERAS]
    # Built before the rollout so that a bad probability is refused first.
    shift = MaskedColourShift(
        in_keys=augmented, mask_keys=[mask_key(c) for c in CAMERAS], p=colour_p, seed=seed
    )
    ensure_writable_file(out, "--out")
    with output_lock(out, "preview --out"):
        episode = expert_episode(task, variant, seed, image_size)
        # OOD variants may hide the objects from the colour prompts: show that, do not refuse it.
        episode = MaskTracker(
            detector=chosen_detector, tracker=chosen_tracker, task=task, allow_empty=True
        )(episode)
        pixmix = FractalPixMix(
            in_keys=[rgb_key(c) for c in CAMERAS],
            out_keys=augmented,
            num_fractals=32,
            fractal_size=128,
            seed=seed,
        )
        episode = shift(pixmix(episode))
        length = episode.batch_size[0]
        chosen = list(steps) if steps else np.linspace(0, length - 1, 5).astype(int).tolist()
        outside = [t for t in chosen if t >= length]
        if outside:
            raise ConfigError(
                f"--steps {outside} lie outside the {length}-step episode; valid steps: 0..{length - 1}"
            )
        atomic_write_png(out, preview_grid(episode, chosen, scale))
    return Path(out), chosen, length
