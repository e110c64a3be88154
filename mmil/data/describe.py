"""What a demonstration dataset holds, and what each camera sees of the task
(``python -m mmil.data describe DIR``).

Beside the episode counts and the action and proprio ranges, the summary answers a question the
masked recipes raise: *which camera shows the task, and how often?* A policy trained on masked
images (``--input-masks``) sees only the task objects and the robot; a camera that rarely shows
the task then carries little but the robot's own body, and the policy leans on the other cameras.
Measured on Meta-World (``docs/METAWORLD.md``), drawer-open's gripper camera shows the drawer in
every step, button-press's the button in one step in six and never at the first: there the scene
camera is the only view of the task, which is where a moved scene camera hurts.

Per camera, from the simulator's masks stored with the demos (``("observation", cam,
"gt_mask")``, absent from imported datasets):

- **task in view**: share of steps whose mask has at least one pixel;
- **task area**: mean share of the image's pixels the mask covers;
- **first step**: share of episodes whose first step shows the task (what a t=0 detector sees);
- **robot area**: mean share covered by the robot's self-mask, where stored.

And for each cache of tracked masks beside the demos (``DIR/masks/<key>/``, written by
:func:`mmil.transforms.compute_masks` when a run trained with masks): the same shares of the
tracked masks, and their mean IoU with the simulator's over the steps where either has a pixel.

Everything is read through the memory maps in chunks of steps, so a dataset larger than memory
can be described; nothing is written into the dataset.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from mmil import keys
from mmil.data.storage import MASK_PARAMS_FILE, MASK_STEPS_DIR, MASKS_DIR, open_steps
from mmil.errors import DatasetError

#: Steps read per chunk: 2,048 RGB frames of 96x128 are 75 MB per camera.
CHUNK_STEPS = 2048


@dataclass(frozen=True)
class MaskCoverage:
    """How much of the task one camera's masks show over a dataset (shares in [0, 1]).

    Attributes:
        in_view: share of steps with at least one mask pixel.
        area: mean share of the image's pixels in the mask.
        first_step: share of episodes whose first step has at least one mask pixel.
        iou: tracked masks only: mean IoU with the simulator's masks over the steps where either
            has a pixel (None for the simulator's own masks, or without them).
    """

    in_view: float
    area: float
    first_step: float
    iou: float | None = None


@dataclass(frozen=True)
class CameraSummary:
    """One camera of a dataset: its image size and, where stored, the simulator's masks."""

    name: str
    image_size: tuple[int, int]
    task: MaskCoverage | None = None
    robot_area: float | None = None


@dataclass(frozen=True)
class TrackedMasks:
    """One cache of tracked masks beside the demos (``DIR/masks/<key>/``).

    Attributes:
        key: the cache's folder name.
        detector, tracker: class names from its ``params.json``.
        cameras: camera -> coverage of the tracked masks.
        stale: the cache was computed for other episodes than the dataset holds now (its
            coverage is then not computed).
    """

    key: str
    detector: str
    tracker: str
    cameras: dict[str, MaskCoverage] = field(default_factory=dict)
    stale: bool = False


@dataclass(frozen=True)
class DatasetSummary:
    """What :func:`describe_demos` found; ``to_json()`` for a machine-readable copy."""

    directory: str
    task: str
    variant: str
    episodes: int
    steps: int
    length_min: int
    length_mean: float
    length_max: int
    successful: float
    control_hz: float
    action_min: list[float]
    action_max: list[float]
    proprio_dim: int | None
    cameras: list[CameraSummary]
    tracked: list[TrackedMasks] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON types (NaN written as null)."""
        return _no_nan(asdict(self))


def describe_demos(directory: str | Path, *, chunk: int = CHUNK_STEPS) -> DatasetSummary:
    """Summarise the dataset in ``directory`` (episodes, ranges, per-camera task coverage).

    Raises:
        DatasetError: no dataset there, an empty one, or a damaged storage (the message names the
            files); ``chunk`` below 1.
    """
    if chunk < 1:
        raise DatasetError(f"chunk must be a positive number of steps, got {chunk}")
    directory = Path(directory)
    meta, steps = open_steps(directory)
    entries = list(steps.keys(include_nested=True, leaves_only=True))
    if keys.ACTION not in entries:
        raise DatasetError(f"storage in '{directory}' lacks the 'action' entry")
    cameras = keys.stored_cameras(entries)
    lengths = [record.length for record in meta.episodes]
    firsts = torch.tensor([0, *lengths[:-1]]).cumsum(0)

    action = steps.get(keys.ACTION)
    action_min = torch.full(action.shape[-1:], math.inf)
    action_max = torch.full(action.shape[-1:], -math.inf)
    for part in _chunks(steps, chunk, [keys.ACTION]):
        flat = part.get(keys.ACTION).float().reshape(-1, action.shape[-1])
        action_min = torch.minimum(action_min, flat.min(0).values)
        action_max = torch.maximum(action_max, flat.max(0).values)

    summaries = []
    for cam in cameras:
        h, w = steps.get(keys.rgb_key(cam)).shape[-2:]
        task = robot = None
        if keys.gt_mask_key(cam) in entries:
            task = _coverage(steps, keys.gt_mask_key(cam), firsts, chunk)
        if keys.robot_mask_key(cam) in entries:
            robot = _coverage(steps, keys.robot_mask_key(cam), firsts, chunk).area
        summaries.append(CameraSummary(cam, (int(h), int(w)), task, robot))

    proprio = steps.get(keys.PROPRIO).shape[-1] if keys.PROPRIO in entries else None
    return DatasetSummary(
        directory=str(directory),
        task=meta.task,
        variant=meta.variant,
        episodes=meta.num_episodes,
        steps=meta.num_steps,
        length_min=min(lengths),
        length_mean=sum(lengths) / len(lengths),
        length_max=max(lengths),
        successful=sum(r.success for r in meta.episodes) / meta.num_episodes,
        control_hz=float(meta.control_hz),
        action_min=action_min.tolist(),
        action_max=action_max.tolist(),
        proprio_dim=None if proprio is None else int(proprio),
        cameras=summaries,
        tracked=list(_tracked(directory, steps, entries, lengths, firsts, chunk)),
    )


def _chunks(steps: TensorDictBase, chunk: int, selected: list[Any]) -> Iterator[TensorDictBase]:
    """Consecutive slices of ``steps`` holding only ``selected`` entries, read into memory."""
    view = steps.select(*selected)
    for start in range(0, steps.batch_size[0], chunk):
        yield view[start : start + chunk]


def _coverage(
    steps: TensorDictBase,
    key: tuple[str, ...],
    firsts: torch.Tensor,
    chunk: int,
    reference: TensorDictBase | None = None,
    reference_key: tuple[str, ...] | None = None,
) -> MaskCoverage:
    """Coverage of the bool masks at ``key``; with ``reference``, also their mean IoU with the
    masks at ``reference_key`` there (the same steps, the same order)."""
    n = steps.batch_size[0]
    present = torch.zeros(n, dtype=torch.bool)
    area_sum = 0.0
    inter_union: list[torch.Tensor] = []
    for start in range(0, n, chunk):
        masks = steps.get(key)[start : start + chunk].reshape(min(chunk, n - start), -1).bool()
        present[start : start + masks.shape[0]] = masks.any(1)
        area_sum += masks.float().mean(1).sum().item()
        if reference is not None:
            ref = reference.get(reference_key)[start : start + chunk].reshape(masks.shape).bool()
            union = (masks | ref).sum(1)
            inter = (masks & ref).sum(1)
            inter_union.append((inter[union > 0] / union[union > 0]).float())
    iou = None
    if reference is not None:
        ious = torch.cat(inter_union)
        iou = float(ious.mean()) if ious.numel() else math.nan
    return MaskCoverage(
        in_view=float(present.float().mean()),
        area=area_sum / n,
        first_step=float(present[firsts].float().mean()),
        iou=iou,
    )


def _tracked(
    directory: Path,
    steps: TensorDictBase,
    entries: list[Any],
    lengths: list[int],
    firsts: torch.Tensor,
    chunk: int,
) -> Iterator[TrackedMasks]:
    """Coverage of each tracked-mask cache beside the demos, in the order of their keys."""
    root = directory / MASKS_DIR
    if not root.is_dir():
        return
    for folder in sorted(p for p in root.iterdir() if (p / MASK_PARAMS_FILE).is_file()):
        path = folder / MASK_PARAMS_FILE
        try:
            params = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise DatasetError(f"unreadable mask cache '{path}': {err}") from err
        detector = str(params.get("detector", {}).get("class", "?")).rsplit(".", 1)[-1]
        tracker = str(params.get("tracker", {}).get("class", "?")).rsplit(".", 1)[-1]
        if params.get("episode_lengths") != lengths:
            yield TrackedMasks(folder.name, detector, tracker, stale=True)
            continue
        try:
            masks = TensorDict.load_memmap(folder / MASK_STEPS_DIR)[: steps.batch_size[0]]
        except Exception as err:  # tensordict raises several types on damaged folders
            raise DatasetError(f"corrupt mask cache '{folder}': {err!r}") from err
        coverage = {}
        for cam in params.get("cameras", []):
            reference = keys.gt_mask_key(cam) in entries
            coverage[cam] = _coverage(
                masks, keys.mask_key(cam), firsts, chunk,
                reference=steps if reference else None,
                reference_key=keys.gt_mask_key(cam) if reference else None,
            )  # fmt: skip
        yield TrackedMasks(folder.name, detector, tracker, coverage)


def format_summary(summary: DatasetSummary) -> str:
    """The summary as the text ``python -m mmil.data describe`` prints."""
    s = summary
    lines = [
        f"{s.directory}: task {s.task}, variant {s.variant}, {s.episodes} episodes, {s.steps} "
        f"steps (length {s.length_min}-{s.length_max}, mean {s.length_mean:.1f}), "
        f"{s.control_hz:g} Hz, {100 * s.successful:.0f} % of the demos successful",
        f"action: {len(s.action_min)} dims, range per dim "
        + ", ".join(f"[{lo:.3g}, {hi:.3g}]" for lo, hi in zip(s.action_min, s.action_max)),
        f"proprio: {s.proprio_dim} dims" if s.proprio_dim is not None else "proprio: none",
        "",
    ]
    rows = [["camera", "image", "task in view", "task area", "first step", "robot area"]]
    for cam in s.cameras:
        size = f"{cam.image_size[0]}x{cam.image_size[1]}"
        if cam.task is None:
            rows.append([cam.name, size, "no simulator masks stored"])
            continue
        robot = "-" if cam.robot_area is None else _pct(cam.robot_area)
        rows.append([cam.name, size, _pct(cam.task.in_view), _pct(cam.task.area),
                     _pct(cam.task.first_step), robot])  # fmt: skip
    lines += ["simulator's masks:", *_table(rows)]
    for cache in s.tracked:
        lines += ["", f"tracked masks masks/{cache.key} ({cache.detector} + {cache.tracker}):"]
        if cache.stale:
            lines.append("computed for other episodes than the dataset holds now (stale)")
            continue
        rows = [["camera", "in view", "area", "first step", "IoU with the simulator's"]]
        for cam, cov in cache.cameras.items():
            iou = "-" if cov.iou is None or math.isnan(cov.iou) else f"{cov.iou:.2f}"
            rows.append([cam, _pct(cov.in_view), _pct(cov.area), _pct(cov.first_step), iou])
        lines += _table(rows)
    rare = [c.name for c in s.cameras if c.task is not None and c.task.in_view < 0.5]
    if rare and len(rare) < len(s.cameras):
        lines += [
            "",
            f"the task is in view of {', '.join(rare)} in under half the steps: a policy on "
            "masked images sees it mostly through the other cameras",
        ]
    return "\n".join(lines)


def _pct(share: float) -> str:
    return f"{100 * share:.1f} %"


def _table(rows: list[list[str]]) -> list[str]:
    """``rows`` (the first the header) as lines of left-aligned columns."""
    widths = [max(len(r[i]) for r in rows if i < len(r)) for i in range(max(map(len, rows)))]
    return ["  " + "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def _no_nan(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_no_nan(v) for v in value]
    return value
