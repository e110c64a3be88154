"""Task-region masks of a whole demonstration directory, computed once and cached beside it.

Layout::

    DIR/masks/<key>/params.json   detector, tracker, cameras and the dataset's episode lengths
    DIR/masks/<key>/steps/        TensorDict memmap, batch [N] aligned with DIR/storage's steps:
                                  ("observation", cam, "mask") bool [N, 1, H, W], "episode", "step"

``<key>`` is a hash of ``params.json``, so different detectors or trackers keep separate caches
and a matching one is reused. The source storage is only read.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict, TensorDictBase
from tqdm.auto import tqdm

from mmil.core.atomic import atomic_directory, atomic_write_text
from mmil.data.storage import MASK_PARAMS_FILE as PARAMS_FILE  # the dataset folder's layout
from mmil.data.storage import MASK_STEPS_DIR as STEPS_DIR
from mmil.data.storage import MASKS_DIR
from mmil.errors import DatasetError
from mmil.keys import EPISODE, STEP, mask_key

from .detectors import Detector
from .mask_tracker import MaskTracker
from .trackers import Tracker

if TYPE_CHECKING:
    from mmil.data import DemoDataset

#: Bumped when the output for the same parameters changes (invalidates caches), a changed
#: default of a detector's or tracker's setting included (the key leaves defaults out). 2: the
#: key leaves out settings at their defaults; 3: ``parts="rigid"`` also shows the confident part
#: cut off from the mask.
MASKS_VERSION = 3


def mask_episodes(
    steps: TensorDictBase, transform: MaskTracker, progress: bool = True
) -> TensorDict:
    """Masks of flat demo steps (batch ``[N]``, consecutive steps of an episode share ``episode``).

    Returns a new TensorDict of batch ``[N]`` holding only the mask keys and ``episode``/``step``
    (when present); ``steps`` is not modified.
    """
    if EPISODE not in steps:
        raise DatasetError("demo steps need an 'episode' entry to be split into episodes")
    _, counts = torch.unique_consecutive(steps.get(EPISODE).reshape(-1), return_counts=True)
    out: dict[Any, list[torch.Tensor]] = {mask_key(c): [] for c in transform.cameras}
    start = 0
    for length in tqdm(counts.tolist(), desc="masks", unit="episode", disable=not progress):
        episode = steps[start : start + length]
        for cam, mask in transform.track_episode(episode).items():
            out[mask_key(cam)].append(mask)
        start += length
    result = TensorDict({k: torch.cat(v) for k, v in out.items()}, steps.batch_size)
    for key in (EPISODE, STEP):
        if key in steps:
            result.set(key, steps.get(key).clone())
    return result


def _describe(obj: object) -> dict[str, Any]:
    """JSON description of a detector/tracker: its class and its plain public settings.

    A setting at its constructor's default is left out, so that a new option added with an
    off default keeps the caches of the settings that existed before it (a changed default
    bumps :data:`MASKS_VERSION` instead).
    """
    plain = (bool, int, float, str, list, tuple, type(None))
    defaults = {
        name: p.default
        for name, p in inspect.signature(type(obj).__init__).parameters.items()
        if p.default is not inspect.Parameter.empty
    }
    settings = {
        k: v
        for k, v in sorted(vars(obj).items())
        if not k.startswith("_")
        and isinstance(v, plain)
        and not (k in defaults and _same(v, defaults[k]))
    }
    return {"class": f"{_cache_module(type(obj).__module__)}.{type(obj).__qualname__}", **settings}


def _cache_module(module: str) -> str:
    """The module a cache key names a class by: the one it had when caches were first keyed,
    before ``transforms/`` had its ``masks/`` and ``augment/`` folders, so that moving a module
    keeps every cache valid (``mmil.transforms.masks.trackers`` -> ``mmil.transforms.trackers``).
    """
    return re.sub(r"^mmil\.transforms\.(masks|augment)\.", "mmil.transforms.", module)


def _same(value: Any, default: Any) -> bool:
    """Whether a setting equals its default (a tuple default and a list setting compare equal)."""
    if isinstance(value, (list, tuple)) and isinstance(default, (list, tuple)):
        return list(value) == list(default)
    return type(value) is type(default) and value == default


def compute_masks(
    dataset: str | Path | DemoDataset,
    detector: Detector | None = None,
    tracker: Tracker | None = None,
    cameras: Sequence[str] | None = None,
    progress: bool = True,
) -> Path:
    """Track task-region masks over every episode of a demo directory; returns the cache folder.

    Args:
        dataset: a directory written by :class:`mmil.data.DemoWriter`, or its already loaded
            :class:`~mmil.data.DemoDataset` (not loaded again).
        detector: t=0 detector (default: :class:`~mmil.transforms.masks.detectors.ColorPromptDetector` for the dataset's task).
        tracker: tracker (default: :class:`~mmil.transforms.masks.trackers.FlowColorTracker`).
        cameras: cameras whose masks the caller needs (default: every stored one); every
            stored camera is tracked and cached, see the comment in the body.
        progress: show a tqdm bar over episodes.

    Returns:
        ``DIR/masks/<key>``; read it with :func:`load_masks`. A cache whose ``params.json``
        matches is returned without recomputing. The write is atomic (temp folder + rename).

    Examples:
        >>> path = compute_masks("data/pick_bottle_from_shelf-id-96x128")  # doctest: +SKIP
        >>> load_masks(path)[mask_key("head")].shape  # doctest: +SKIP
        torch.Size([3012, 1, 96, 128])
    """
    from mmil.data import DemoDataset, load_demos  # optional for in-memory users

    demos = dataset if isinstance(dataset, DemoDataset) else load_demos(dataset)
    if demos.directory is None:
        raise DatasetError(
            "compute_masks caches the masks beside the demos: pass their folder or a dataset "
            "opened with mmil.data.load_demos"
        )
    dataset_dir = Path(demos.directory)
    stored = list(demos.cameras)
    missing = [c for c in cameras or () if c not in stored]
    if missing:
        raise DatasetError(
            f"cameras {missing} are not in '{dataset_dir}'. Valid choices: {', '.join(stored)}"
        )
    # Every stored camera is tracked, whichever ones the caller needs: the cameras share one
    # colour model learned at t=0, so a camera that cannot see the objects at t=0 still can
    # pick them up later, and a one-camera ablation gets the same masks as the full model.
    transform = MaskTracker(stored, detector, tracker, task=demos.meta.task)
    params = {
        "version": MASKS_VERSION,
        "task": demos.meta.task,
        "cameras": stored,
        "episode_lengths": [r.length for r in demos.meta.episodes],
        "detector": _describe(transform.detector),
        "tracker": _describe(transform.tracker),
    }
    text = json.dumps(params, sort_keys=True, indent=1)
    key = hashlib.sha256(text.encode()).hexdigest()[:12]
    final = dataset_dir / MASKS_DIR / key
    if (final / PARAMS_FILE).exists() and (final / PARAMS_FILE).read_text() == text:
        return final
    steps = demos.buffer.storage.get(range(len(demos)))
    masks = mask_episodes(steps, transform, progress=progress)
    with atomic_directory(final) as tmp:
        masks.memmap(tmp / STEPS_DIR)
        atomic_write_text(tmp / PARAMS_FILE, text)
    return final


def load_masks(path: str | Path) -> TensorDictBase:
    """The cached masks (memory-mapped TensorDict of batch ``[N]``) written by :func:`compute_masks`."""
    path = Path(path)
    if not (path / PARAMS_FILE).exists() or not (path / STEPS_DIR).exists():
        raise DatasetError(f"'{path}' is not a mask cache written by compute_masks")
    return TensorDict.load_memmap(path / STEPS_DIR)
