"""Demonstrations on disk: a TorchRL ``LazyMemmapStorage`` of flat steps plus a ``meta.json``.

Layout of a demonstration directory ``DIR``::

    DIR/meta.json     task, variant, image_size, control_hz, collection seed, format version and
                      one record per stored episode (episode id, seed, attempt, length,
                      initial_distance, success). The source of truth: only the first
                      ``num_steps`` steps of the storage are valid.
    DIR/storage/      LazyMemmapStorage whose ``scratch_dir`` is this folder, so dumping and
                      loading never copy the data (docs/CALIBRATION.md: dumping elsewhere copies the
                      whole preallocated capacity).

Every stored step carries ``episode`` and ``step`` (int64), every root observation key of the
env step (both cameras' ``rgb``, ``gt_mask``, ``robot_mask``, ``proprio``, ``info`` entries),
``action`` and the ``("next", ...)`` flags in :data:`NEXT_FLAGS`. Next observations (images) are
not stored: they are the following step's observation, so windows are built from consecutive
steps of one episode and storing them would double the size.

Crash safety: an episode's steps are written into the memory map first, then ``meta.json`` is
replaced atomically (temp file in the same folder, fsync, ``os.replace``). A collection killed at
any moment keeps every episode whose record reached ``meta.json``; steps written beyond it are
ignored by :func:`load_demos` and overwritten when the collection resumes.

Damage detection (:mod:`mmil.integrity`): each episode's record carries a CRC-32 per storage file
of its rows, committed in the same atomic ``meta.json`` write as the record. Every open checks
the size of every storage file, the episode and step columns and those checksums before anything
maps a file, and refuses a damaged dataset with a :class:`~mmil.errors.DatasetError` that names
the files and the episodes affected; nothing here ever grows or zero-fills a file it reads.
``python -m mmil.data verify DIR`` reports the damage and ``--repair`` drops the damaged episodes
(``python -m mmil.collect`` with the same arguments then collects them again, from the same
seeds). Datasets written before checksums existed get the size and row checks only.

Capacity: episodes arrive one by one with unknown lengths. The writer preallocates the capacity it
is told (the collector passes ``episodes_left * max_steps``; memmap files are sparse, so unused
capacity costs no disk blocks), doubles it by copying into a fresh storage if it runs out, and
compacts the storage to exactly the stored steps when it is closed. Opening an existing dataset for
append copies its valid steps into a storage sized for the new episodes (this also drops any
trailing steps of an interrupted episode). Both copies go through :func:`_rebuild_storage`, which
swaps folders in an order that a crash at any point can be recovered from.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    TensorDictReplayBuffer,
    TensorStorage,
)

from mmil import keys
from mmil.atomic import atomic_write_json, fsync_dir
from mmil.errors import DatasetError, run_cli
from mmil.integrity import (
    StorageReport,
    check_storage,
    episode_checksums,
    read_rows,
    storage_files,
)
from mmil.locks import DirectoryLock

#: Bumped whenever the on-disk layout changes incompatibly.
FORMAT_VERSION = 1
META_FILE = "meta.json"
STORAGE_DIR = "storage"
#: ``("next", flag)`` entries kept per step; every other ``next`` entry (images...) is dropped.
NEXT_FLAGS: tuple[str, ...] = ("reward", "done", "terminated", "truncated", keys.SUCCESS)
# Temporary folders of a storage rebuild (see _rebuild_storage for the swap order).
_NEW_DIR = "storage.new"
_OLD_DIR = "storage.old"
# The meta.json of an interrupted repair, committed once its storage is in place.
_PENDING_META = ".meta.repair.json"
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeRecord:
    """Metadata of one stored episode.

    Attributes:
        episode: id of the episode (equals the stored ``episode`` key): its index in collection
            order, from which the collector derives its seed. Ids are unique; after a repair
            dropped episodes the ids have gaps, which the next collection fills.
        seed: env seed that generated the episode.
        attempt: which try of this episode index succeeded (0 = first seed).
        length: number of stored steps.
        initial_distance: robot-to-target distance at reset in metres (NaN if unknown).
        success: whether the expert solved the task.
        checksums: CRC-32 of the episode's rows per storage file (``{"action.memmap":
            "1c291ca3", ...}``); None for episodes stored before mmil wrote checksums.
    """

    episode: int
    seed: int
    attempt: int
    length: int
    initial_distance: float
    success: bool
    checksums: dict[str, str] | None = field(default=None, hash=False)


@dataclass
class DemoMeta:
    """Contents of ``meta.json``.

    Examples:
        >>> meta = DemoMeta("pick_bottle_from_shelf", "id", (96, 128), 10.0, seed=0)
        >>> meta.num_steps, meta.num_episodes
        (0, 0)
    """

    task: str
    variant: str
    image_size: tuple[int, int]
    control_hz: float
    seed: int
    episodes: list[EpisodeRecord] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    @property
    def num_steps(self) -> int:
        """Number of valid steps in the storage."""
        return sum(r.length for r in self.episodes)

    @property
    def num_episodes(self) -> int:
        """Number of stored episodes."""
        return len(self.episodes)

    def free_episode_id(self) -> int:
        """The smallest episode id not stored (the next one to collect)."""
        used = {r.episode for r in self.episodes}
        return next(i for i in range(len(used) + 1) if i not in used)

    def to_json(self) -> dict[str, Any]:
        """A JSON-serialisable dict (NaN distances become null, which strict JSON readers accept)."""
        out = asdict(self)
        out["image_size"] = list(self.image_size)
        out["num_steps"] = self.num_steps
        for rec in out["episodes"]:
            if math.isnan(rec["initial_distance"]):
                rec["initial_distance"] = None
        return out

    @classmethod
    def from_json(cls, raw: dict[str, Any]) -> DemoMeta:
        """Inverse of :meth:`to_json`; raises ``KeyError``/``TypeError`` on a malformed dict."""
        episodes = [
            EpisodeRecord(
                episode=int(r["episode"]),
                seed=int(r["seed"]),
                attempt=int(r["attempt"]),
                length=int(r["length"]),
                initial_distance=float("nan")
                if r["initial_distance"] is None
                else float(r["initial_distance"]),
                success=bool(r["success"]),
                checksums=_checksums_from_json(r.get("checksums")),
            )
            for r in raw["episodes"]
        ]
        meta = cls(
            task=str(raw["task"]),
            variant=str(raw["variant"]),
            image_size=(int(raw["image_size"][0]), int(raw["image_size"][1])),
            control_hz=float(raw["control_hz"]),
            seed=int(raw["seed"]),
            episodes=episodes,
            extra=dict(raw.get("extra", {})),
            format_version=int(raw["format_version"]),
        )
        if int(raw["num_steps"]) != meta.num_steps:
            raise TypeError(f"num_steps {raw['num_steps']} != sum of episode lengths")
        return meta


def _checksums_from_json(raw: Any) -> dict[str, str] | None:
    if raw is None:
        return None
    if not isinstance(raw, dict) or not all(isinstance(v, str) for v in raw.values()):
        raise TypeError(f"checksums must map file names to hex strings, got {raw!r}")
    return {str(k): v for k, v in raw.items()}


def read_meta(directory: str | Path) -> DemoMeta:
    """Read ``DIR/meta.json``; raises :class:`DatasetError` if missing, corrupt or too new."""
    path = Path(directory) / META_FILE
    if not path.is_file():
        raise DatasetError(
            f"no demonstration dataset at '{directory}': {META_FILE} is missing "
            "(collect one with `python -m mmil.collect --out DIR`)"
        )
    try:
        meta = DemoMeta.from_json(json.loads(path.read_text()))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, IndexError) as err:
        raise DatasetError(f"corrupt {path}: {err!r}") from err
    if meta.format_version != FORMAT_VERSION:
        raise DatasetError(
            f"{path} has format version {meta.format_version}; this mmil reads {FORMAT_VERSION}"
        )
    return meta


def write_meta_atomic(directory: str | Path, meta: DemoMeta) -> None:
    """Replace ``DIR/meta.json`` so that readers see either the old or the new file, never half."""
    atomic_write_json(Path(directory) / META_FILE, meta.to_json(), indent=1)


def _valid_storage_dir(directory: Path) -> Path | None:
    """Folder holding the valid storage, also mid-rebuild (read-only: never repairs anything).

    The rebuild renames ``storage -> storage.old`` only once ``storage.new`` is complete, so if
    ``storage`` is missing while ``storage.old`` exists, ``storage.new`` is the valid copy.
    """
    if (directory / STORAGE_DIR).is_dir():
        return directory / STORAGE_DIR
    if (directory / _OLD_DIR).is_dir() and (directory / _NEW_DIR).is_dir():
        return directory / _NEW_DIR
    return None


def _recover_storage(directory: Path) -> None:
    """Finish or undo a storage rebuild or repair that a crash interrupted (writers only)."""
    if not (directory / STORAGE_DIR).is_dir() and (directory / _OLD_DIR).is_dir():
        if (directory / _NEW_DIR).is_dir():
            os.replace(directory / _NEW_DIR, directory / STORAGE_DIR)
        else:
            os.replace(directory / _OLD_DIR, directory / STORAGE_DIR)
    for stale in (_NEW_DIR, _OLD_DIR):
        shutil.rmtree(directory / stale, ignore_errors=True)
    pending = directory / _PENDING_META
    if pending.is_file():
        # A repair writes its meta.json here, swaps the storage, then renames it over meta.json:
        # if the storage already holds the repaired rows, finish the rename, else undo.
        try:
            meta = DemoMeta.from_json(json.loads(pending.read_text()))
            report = check_storage(directory / STORAGE_DIR, meta.episodes, checksums=False)
        except (OSError, ValueError, KeyError, TypeError, DatasetError):
            report = None
        if report is not None and (not meta.episodes or not report.damages):
            os.replace(pending, directory / META_FILE)
            fsync_dir(directory)
        else:
            pending.unlink()


def _check_steps(directory: Path, storage_dir: Path, meta: DemoMeta) -> StorageReport:
    """Check the storage against ``meta`` (:mod:`mmil.integrity`); refuse it if damaged.

    Raises:
        DatasetError: naming every damaged file and the episodes affected.
    """
    report = check_storage(storage_dir, meta.episodes)
    if report.damages:
        raise DatasetError(
            f"the demonstration dataset '{directory}' is damaged: "
            + "; ".join(str(d) for d in report.damages)
            + f". Run `python -m mmil.data verify {directory}` for the report and add --repair "
            "to drop the damaged episodes (python -m mmil.collect then collects them again)"
        )
    if report.unchecked:
        _log.info(
            "%d of %d episodes in '%s' have no checksums (collected before mmil stored them): "
            "only their file sizes and rows are checked",
            len(report.unchecked), meta.num_episodes, directory,
        )  # fmt: skip
    return report


def _load_steps(directory: Path, storage_dir: Path, meta: DemoMeta) -> TensorDictBase:
    """Memory-mapped view of the steps ``meta`` records (no copy), checked before mapping."""
    _check_steps(directory, storage_dir, meta)
    try:
        steps = TensorDict.load_memmap(storage_dir)
    except Exception as err:  # tensordict raises several types on damaged folders
        raise DatasetError(f"corrupt storage in '{storage_dir}': {err!r}") from err
    return steps[: meta.num_steps]


def _rebuild_storage(directory: Path, steps: TensorDictBase, capacity: int) -> LazyMemmapStorage:
    """Copy ``steps`` into a new storage of ``capacity`` at ``DIR/storage``, crash-safely.

    Order: fill ``storage.new`` completely, rename ``storage -> storage.old``, rename
    ``storage.new -> storage``, delete ``storage.old``; :func:`_recover_storage` and
    :func:`_valid_storage_dir` understand every intermediate state.
    """
    new_dir = directory / _NEW_DIR
    shutil.rmtree(new_dir, ignore_errors=True)
    new = LazyMemmapStorage(capacity, scratch_dir=new_dir, existsok=True)
    new.set(range(steps.batch_size[0]), steps)
    new.dumps(new_dir)
    del new  # its memory maps name the temporary folder; reopen from the final one below
    if (directory / STORAGE_DIR).is_dir():
        os.replace(directory / STORAGE_DIR, directory / _OLD_DIR)
    os.replace(new_dir, directory / STORAGE_DIR)
    fsync_dir(directory)
    shutil.rmtree(directory / _OLD_DIR, ignore_errors=True)
    storage = LazyMemmapStorage(capacity, scratch_dir=directory / STORAGE_DIR, existsok=True)
    storage.loads(directory / STORAGE_DIR)
    return storage


class DemoWriter:
    """Appends successful episodes to a demonstration directory, resuming an existing one.

    Args:
        directory: dataset folder (created if missing).
        meta: task, variant, image size, control rate and collection seed of the dataset; its
            ``episodes`` are ignored. If ``DIR/meta.json`` exists, these fields must match it
            (else :class:`DatasetError` names the mismatch) and new episodes are appended.
        capacity: steps to preallocate for the episodes still to come (a hint: the storage
            doubles when it runs out).

    The directory is locked while the writer is open, so two collections cannot interleave.

    Examples:
        >>> writer = DemoWriter("data/demo", DemoMeta("pick_bottle_from_shelf", "id", (96, 128),
        ...                                          10.0, seed=0), capacity=5000)  # doctest: +SKIP
        >>> writer.add_episode(rollout, seed=17, initial_distance=0.8)  # doctest: +SKIP
        >>> writer.close()  # doctest: +SKIP
    """

    def __init__(self, directory: str | Path, meta: DemoMeta, *, capacity: int) -> None:
        if capacity < 1:
            raise DatasetError(f"capacity must be >= 1 step, got {capacity}")
        self.directory = Path(directory)
        self._lock = lock_dataset(self.directory)
        try:
            self._open(meta, capacity)
        except BaseException:
            self._lock.release()  # a failed open leaves the directory usable
            raise

    def _open(self, meta: DemoMeta, capacity: int) -> None:
        _recover_storage(self.directory)
        found = read_meta(self.directory) if (self.directory / META_FILE).is_file() else None
        if found is not None and found.num_episodes > 0:
            check_same_dataset(self.directory, found, meta)
            self.meta = found
        else:
            # Nothing is stored under an episode-less meta.json (e.g. a collection that failed
            # before its first episode): it does not pin the task or the seed.
            self.meta = DemoMeta(
                meta.task, meta.variant, tuple(meta.image_size), meta.control_hz, meta.seed,
                extra=dict(meta.extra),
            )  # fmt: skip
        self._storage: LazyMemmapStorage | None = None
        n = self.meta.num_steps
        if n > 0:
            steps = _load_steps(self.directory, self.directory / STORAGE_DIR, self.meta)
            self._storage = _rebuild_storage(self.directory, steps, n + capacity)
        else:
            # Nothing valid yet: whatever a crashed first episode left behind is garbage.
            shutil.rmtree(self.directory / STORAGE_DIR, ignore_errors=True)
            self._capacity_hint = capacity
        write_meta_atomic(self.directory, self.meta)

    @property
    def num_episodes(self) -> int:
        """Episodes stored so far (including those found when resuming)."""
        return self.meta.num_episodes

    @property
    def next_index(self) -> int:
        """Id the next :meth:`add_episode` gives its episode (the smallest one not stored)."""
        return self.meta.free_episode_id()

    def add_episode(
        self,
        episode: TensorDictBase,
        *,
        seed: int,
        attempt: int = 0,
        initial_distance: float = float("nan"),
        success: bool = True,
    ) -> EpisodeRecord:
        """Store one episode (batch ``[T]``, an env rollout) and commit it to ``meta.json``.

        Root entries are stored as they are; of ``next`` only :data:`NEXT_FLAGS`. The
        ``episode`` (:attr:`next_index`) and ``step`` keys are added here, and the record
        carries the CRC-32 of the written rows of every storage file.

        Raises:
            DatasetError: empty or non-1-D episode, no ``action``, wrong image size, or keys,
                shapes or dtypes that differ from the episodes already stored.
        """
        steps = self._select(episode)
        length = steps.batch_size[0]
        index = self.next_index
        steps[keys.EPISODE] = torch.full((length,), index, dtype=torch.int64)
        steps[keys.STEP] = torch.arange(length, dtype=torch.int64)
        start = self.meta.num_steps
        if self._storage is None:
            self._storage = LazyMemmapStorage(
                self._capacity_hint, scratch_dir=self.directory / STORAGE_DIR, existsok=True
            )
        else:
            _check_same_schema(self._storage.get(0), steps)
            if start + length > self._storage.max_size:
                grown = max(2 * self._storage.max_size, start + length)
                self._storage = _rebuild_storage(self.directory, self._stored(), grown)
        self._storage.set(range(start, start + length), steps)
        storage_dir = self.directory / STORAGE_DIR
        self._storage.dumps(storage_dir)
        # Read back from the files, the bytes every later check reads.
        checksums = episode_checksums(storage_dir, storage_files(storage_dir), start, length)
        record = EpisodeRecord(index, int(seed), int(attempt), length, float(initial_distance),
                               bool(success), checksums)  # fmt: skip
        self.meta.episodes.append(record)
        write_meta_atomic(self.directory, self.meta)
        return record

    def record_failure(self, *, index: int, attempt: int, seed: int) -> None:
        """Note in ``meta.extra["failed_attempts"]`` that a try of episode ``index`` failed."""
        failures = self.meta.extra.setdefault("failed_attempts", [])
        failures.append({"episode": int(index), "attempt": int(attempt), "seed": int(seed)})
        write_meta_atomic(self.directory, self.meta)

    def close(self) -> None:
        """Compact the storage to the stored steps and release the directory lock."""
        if not self._lock.held:
            return
        n = self.meta.num_steps
        if self._storage is not None and n < self._storage.max_size:
            self._storage = _rebuild_storage(self.directory, self._stored(), n)
        self._storage = None
        self._lock.release()

    def __enter__(self) -> DemoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _stored(self) -> TensorDictBase:
        return self._storage.get(slice(0, self.meta.num_steps))

    def _select(self, episode: TensorDictBase) -> TensorDictBase:
        if episode.batch_dims != 1 or episode.batch_size[0] == 0:
            raise DatasetError(
                f"an episode must have batch size [T] with T > 0, got {list(episode.batch_size)}"
            )
        if keys.ACTION not in episode:
            raise DatasetError("an episode must contain an 'action' entry")
        root = episode.exclude(keys.NEXT)
        flags = [(keys.NEXT, f) for f in NEXT_FLAGS if (keys.NEXT, f) in episode.keys(True)]
        steps = root.update(episode.select(*flags)).clone()
        height, width = self.meta.image_size
        for cam in keys.CAMERAS:
            rgb = steps.get(keys.rgb_key(cam), None)
            if rgb is not None and tuple(rgb.shape[-2:]) != (height, width):
                raise DatasetError(
                    f"{cam} images are {tuple(rgb.shape[-2:])} but the dataset's image_size is "
                    f"{(height, width)}"
                )
        return steps


def lock_dataset(directory: Path) -> DirectoryLock:
    """The exclusive lock of a dataset folder (created if missing) that every writer holds.

    Raises:
        DatasetError: another process (a collection, a repair) holds it.
    """
    return DirectoryLock(
        directory,
        "demonstration dataset",
        error=DatasetError,
        advice="wait for that collection or repair to finish, or choose another --out",
    )


def check_same_dataset(
    directory: str | Path,
    found: DemoMeta,
    wanted: DemoMeta,
    fields: tuple[str, ...] = ("task", "variant", "image_size", "seed"),
) -> None:
    """Raise :class:`DatasetError` naming each of ``fields`` that differs (appending needs the
    collection seed to match too, or the episode seeds of one dataset would mix two schemes)."""
    mismatches = [
        f"{name} {getattr(found, name)!r} (requested {getattr(wanted, name)!r})"
        for name in fields
        if _as_plain(getattr(found, name)) != _as_plain(getattr(wanted, name))
    ]
    if mismatches:
        raise DatasetError(
            f"'{directory}' already holds a different dataset: " + ", ".join(mismatches)
            + "; choose another --out or delete it"
        )  # fmt: skip


def _as_plain(value: object) -> object:
    return tuple(value) if isinstance(value, (list, tuple)) else value


def _check_same_schema(stored: TensorDictBase, new: TensorDictBase) -> None:
    have = {k: (v.shape, v.dtype) for k, v in stored.items(True, True)}
    want = {k: (v.shape[1:], v.dtype) for k, v in new.items(True, True)}
    if have != want:
        diff = sorted(str(k) for k in set(have.items()) ^ set(want.items()))
        raise DatasetError(f"episode entries differ from the stored ones: {', '.join(diff)}")


class DemoDataset:
    """A loaded demonstration directory: a replay buffer over its steps plus its metadata.

    Attributes:
        meta: the parsed ``meta.json``.
        buffer: a ``TensorDictReplayBuffer`` over the valid steps (memory-mapped, or in RAM with
            ``in_memory=True``). It is meant for sampling: extending it would overwrite demos.

    Examples:
        >>> demos = load_demos("data/pick_bottle_from_shelf-id-96x128")  # doctest: +SKIP
        >>> demos.episode(0)["action"].shape  # doctest: +SKIP
        torch.Size([61, 7])
    """

    def __init__(self, meta: DemoMeta, buffer: TensorDictReplayBuffer) -> None:
        self.meta = meta
        self.buffer = buffer

    def __len__(self) -> int:
        return self.meta.num_steps

    @property
    def num_episodes(self) -> int:
        """Number of stored episodes."""
        return self.meta.num_episodes

    def episode_slices(self) -> list[slice]:
        """Step range of each episode in the storage, in episode order."""
        out, start = [], 0
        for record in self.meta.episodes:
            out.append(slice(start, start + record.length))
            start += record.length
        return out

    def episode(self, index: int) -> TensorDictBase:
        """All steps of episode ``index`` (batch ``[T]``)."""
        if not 0 <= index < self.num_episodes:
            raise DatasetError(f"episode {index} out of range: the dataset has {self.num_episodes}")
        return self.buffer.storage.get(self.episode_slices()[index])

    def __repr__(self) -> str:
        m = self.meta
        return (
            f"DemoDataset(task={m.task!r}, variant={m.variant!r}, image_size={m.image_size}, "
            f"episodes={m.num_episodes}, steps={m.num_steps})"
        )


def load_demos(
    directory: str | Path,
    *,
    in_memory: bool = False,
    batch_size: int | None = None,
    **buffer_kwargs: Any,
) -> DemoDataset:
    """Open a demonstration directory written by :class:`DemoWriter` (``python -m mmil.collect``).

    Args:
        directory: the dataset folder.
        in_memory: copy the steps into RAM (faster random access, costs the dataset's size).
        batch_size: default batch size of ``buffer.sample()``.
        **buffer_kwargs: forwarded to ``TensorDictReplayBuffer`` (e.g. ``sampler``).

    Raises:
        DatasetError: the folder, ``meta.json`` or the storage is missing, empty or damaged
            (the message names the damaged files and the episodes affected).
    """
    directory = Path(directory)
    meta = read_meta(directory)
    if meta.num_episodes == 0:
        raise DatasetError(f"the dataset in '{directory}' holds no episodes yet")
    storage_dir = _valid_storage_dir(directory)
    if storage_dir is None:
        raise DatasetError(f"'{directory}' has {META_FILE} but no {STORAGE_DIR}/ folder")
    steps = _load_steps(directory, storage_dir, meta)
    if keys.EPISODE not in steps or keys.ACTION not in steps:
        raise DatasetError(f"storage in '{storage_dir}' lacks the 'episode' or 'action' entries")
    if in_memory:
        storage = LazyTensorStorage(meta.num_steps)
        storage.set(range(meta.num_steps), steps)
    else:
        # A TensorStorage over the sliced memmap view: zero-copy, and its length is exactly the
        # steps meta.json vouches for (a crashed episode's trailing steps stay invisible).
        storage = TensorStorage(steps)
    buffer = TensorDictReplayBuffer(storage=storage, batch_size=batch_size, **buffer_kwargs)
    return DemoDataset(meta, buffer)


def verify_demos(directory: str | Path, *, repair: bool = False) -> StorageReport:
    """Check every episode of a dataset (:mod:`mmil.integrity`); with ``repair``, drop the
    damaged ones.

    A repair copies the intact episodes into a fresh storage (crash-safely, under the dataset's
    lock), keeps their ids and lists the dropped ones in ``meta.extra["dropped_episodes"]``;
    ``python -m mmil.collect`` with the same arguments then collects them again from their
    seeds.

    Returns:
        The report of the dataset as it was found (before any repair).

    Raises:
        DatasetError: there is no dataset at ``directory``, or (repair) another process writes it.
    """
    directory = Path(directory)
    if not repair:
        meta = read_meta(directory)
        if meta.num_episodes == 0:
            return StorageReport()
        storage_dir = _valid_storage_dir(directory) or directory / STORAGE_DIR
        return check_storage(storage_dir, meta.episodes)
    with lock_dataset(directory):
        _recover_storage(directory)
        meta = read_meta(directory)
        if meta.num_episodes == 0:
            return StorageReport()
        report = check_storage(directory / STORAGE_DIR, meta.episodes)
        if report.damages:
            _drop_episodes(directory, meta, report)
    return report


def _drop_episodes(directory: Path, meta: DemoMeta, report: StorageReport) -> None:
    """Rewrite the storage with the episodes ``report`` leaves intact, then commit the meta."""
    damaged = set(report.damaged_episodes)
    starts = np.cumsum([0] + [r.length for r in meta.episodes])
    kept = [(r, s) for r, s in zip(meta.episodes, starts) if r.episode not in damaged]
    dropped = [
        {"episode": r.episode, "seed": r.seed, "attempt": r.attempt}
        for r in meta.episodes
        if r.episode in damaged
    ]
    extra = {**meta.extra, "dropped_episodes": [*meta.extra.get("dropped_episodes", []), *dropped]}
    repaired = replace(meta, episodes=[r for r, _ in kept], extra=extra)
    # Committed by a rename once the storage holds exactly the kept rows; _recover_storage
    # finishes the rename if a crash comes in between.
    pending = directory / _PENDING_META
    atomic_write_json(pending, repaired.to_json(), indent=1)
    if kept:
        rows = np.concatenate([np.arange(s, s + r.length) for r, s in kept])
        steps = read_rows(directory / STORAGE_DIR, report.files, rows)
        _rebuild_storage(directory, steps, len(rows))
    else:
        shutil.rmtree(directory / STORAGE_DIR, ignore_errors=True)
    os.replace(pending, directory / META_FILE)
    fsync_dir(directory)


def format_report(directory: Path, meta: DemoMeta, report: StorageReport) -> str:
    """The text ``python -m mmil.data verify`` prints for ``report``."""
    lines = [f"{directory}: {meta.num_episodes} episodes, {meta.num_steps} steps"]
    lines += [f"  damaged: {damage}" for damage in report.damages]
    damaged = report.damaged_episodes
    if report.damages:
        lines.append(
            f"{len(damaged)} of {meta.num_episodes} episodes damaged"
            + (f": {', '.join(map(str, damaged))}" if damaged else "")
        )
    else:
        lines.append("intact")
    if report.unchecked:
        lines.append(
            f"{len(report.unchecked)} episodes have no checksums (collected before mmil stored "
            "them): only their file sizes and rows were checked"
        )
    return "\n".join(lines)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.data",
        description="Check demonstration datasets written by python -m mmil.collect.",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    verify = commands.add_parser(
        "verify",
        help="check file sizes, episode rows and checksums; exit 1 if anything is damaged",
        description="Check every storage file's size, every episode's rows and its checksums.",
    )
    verify.add_argument("directory", type=Path, metavar="DIR", help="the dataset folder")
    verify.add_argument(
        "--repair",
        action="store_true",
        help="drop the damaged episodes (python -m mmil.collect with the same arguments then "
        "collects them again)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mmil.data``: 0 intact (or repaired), 1 damaged, 2 error."""
    args = _parser().parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)

    def body() -> int:
        before = read_meta(args.directory)
        report = verify_demos(args.directory, repair=args.repair)
        print(format_report(args.directory, before, report))
        if args.repair and report.damages:
            after = read_meta(args.directory)
            report = verify_demos(args.directory)
            print(f"repaired: kept {after.num_episodes} episodes, {after.num_steps} steps")
            print(format_report(args.directory, after, report))
        return 1 if report.damages else 0

    return run_cli(body, "a repair in progress is finished or undone by the next writer")


if __name__ == "__main__":
    sys.exit(main())
