"""Damage detection of a demonstration storage: file sizes, episode rows and CRC-32 checksums.

A ``LazyMemmapStorage`` folder holds one ``<key>.memmap`` file per entry (nested keys in
subfolders) and, in every folder, tensordict's ``meta.json`` with each entry's dtype and shape.
``TensorDict.load_memmap`` maps the files at those shapes with ``torch.from_file``, which grows a
short file back to size with zeros: a truncated action file then loads as zero actions. So the
files are checked here, before anything maps them:

- **size**: every declared file exists and holds exactly rows x bytes-per-row, and the storage
  has at least the steps the dataset's ``meta.json`` records;
- **rows**: the ``episode`` and ``step`` columns of each episode's rows match its record;
- **content**: each episode's CRC-32 per file, computed from the written bytes when the episode
  was stored and committed in the same atomic ``meta.json`` write as its record. Episodes of
  datasets collected before checksums existed get the size and row checks only.

Files are read through read-only numpy memory maps clipped to their real size, so checking never
changes a file. CRC-32 (as in zip and PNG) detects accidental damage, not tampering; it runs at
about 2 GB/s here, a small part of a dataset's load.

Examples:
    >>> report = check_storage(Path("data/demo/storage"), demos.meta.episodes)  # doctest: +SKIP
    >>> report.damaged_episodes  # doctest: +SKIP
    [3, 4]
"""

from __future__ import annotations

import json
import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from tensordict import TensorDict

from mmil import keys
from mmil.errors import DatasetError

if TYPE_CHECKING:
    from mmil.data.meta import StoredEpisode

_TENSORDICT_META = "meta.json"
_SUFFIX = ".memmap"


@dataclass(frozen=True)
class StoredFile:
    """One memmap file of a storage, as its folder's tensordict ``meta.json`` declares it.

    Attributes:
        path: relative to the storage folder, e.g. ``observation/head/rgb.memmap``.
        dtype: element type.
        shape: declared shape, rows first.
    """

    path: str
    dtype: torch.dtype
    shape: tuple[int, ...]

    @property
    def key(self) -> tuple[str, ...]:
        """The nested tensordict key, e.g. ``("observation", "head", "rgb")``."""
        return tuple(self.path.removesuffix(_SUFFIX).split("/"))

    @property
    def rows(self) -> int:
        return self.shape[0]

    @property
    def row_bytes(self) -> int:
        return math.prod(self.shape[1:]) * self.dtype.itemsize


@dataclass(frozen=True)
class Damage:
    """One problem found in a storage.

    Attributes:
        file: the storage file concerned, relative to the dataset folder.
        problem: what is wrong with it.
        episodes: ids of the episodes whose steps it makes unusable (empty: the file is wrong but
            no recorded step is lost, e.g. a file that grew).
    """

    file: str
    problem: str
    episodes: tuple[int, ...] = ()

    def __str__(self) -> str:
        return f"{self.file} {self.problem}" + (
            f" (episodes {_ranges(self.episodes)})" if self.episodes else ""
        )


@dataclass
class StorageReport:
    """What :func:`check_storage` found.

    Attributes:
        damages: every problem, one per file and kind.
        unchecked: ids of the episodes that carry no checksums (their content is not verified).
        files: the storage's files (empty if its layout could not be read).
    """

    damages: list[Damage] = field(default_factory=list)
    unchecked: list[int] = field(default_factory=list)
    files: list[StoredFile] = field(default_factory=list)

    @property
    def damaged_episodes(self) -> list[int]:
        """Sorted ids of every episode some damage makes unusable."""
        return sorted({e for d in self.damages for e in d.episodes})


def storage_files(storage_dir: Path) -> list[StoredFile]:
    """The memmap files a storage folder declares (tensordict's per-folder ``meta.json``).

    Raises:
        DatasetError: a ``meta.json`` is missing or not the layout tensordict writes.
    """
    out: list[StoredFile] = []
    _collect_files(Path(storage_dir), "", out)
    if not out:
        raise DatasetError(f"storage '{storage_dir}' declares no memmap files")
    return out


def _collect_files(folder: Path, prefix: str, out: list[StoredFile]) -> None:
    path = folder / _TENSORDICT_META
    try:
        entries = json.loads(path.read_text())
        for name, entry in entries.items():
            if not isinstance(entry, dict):
                continue  # the folder's own batch shape, device and type
            if "dtype" in entry:
                dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."))
                if not isinstance(dtype, torch.dtype):
                    raise TypeError(f"unknown dtype {entry['dtype']!r}")
                shape = tuple(int(s) for s in entry["shape"])
                out.append(StoredFile(f"{prefix}{name}{_SUFFIX}", dtype, shape))
            elif entry.get("type") == "TensorDict":
                _collect_files(folder / name, f"{prefix}{name}/", out)
    except (OSError, ValueError, TypeError, KeyError, AttributeError) as err:
        raise DatasetError(f"cannot read the storage layout {path}: {err!r}") from err


def episode_checksums(
    storage_dir: Path, files: Sequence[StoredFile], start: int, length: int
) -> dict[str, str]:
    """CRC-32 (8 hex digits) of rows ``start .. start+length-1`` of every file, by file path."""
    out = {}
    for f in files:
        with open(Path(storage_dir) / f.path, "rb") as handle:
            handle.seek(int(start) * f.row_bytes)
            data = handle.read(int(length) * f.row_bytes)
        out[f.path] = f"{zlib.crc32(data):08x}"
    return out


def check_storage(
    storage_dir: Path, records: Sequence[StoredEpisode], *, checksums: bool = True
) -> StorageReport:
    """Check a storage against the episode records of its dataset's ``meta.json``.

    Args:
        storage_dir: the storage folder (``DIR/storage``).
        records: the dataset's episodes, in storage order.
        checksums: also verify the recorded CRC-32s (the size and row checks always run).
    """
    storage_dir = Path(storage_dir)
    report = StorageReport(unchecked=[r.episode for r in records if not r.checksums])
    ids = [r.episode for r in records]
    try:
        report.files = storage_files(storage_dir)
    except DatasetError as err:
        report.damages.append(Damage(_name(storage_dir, _TENSORDICT_META), str(err), tuple(ids)))
        return report
    starts = np.cumsum([0] + [r.length for r in records])
    declared = min(f.rows for f in report.files)
    if declared < starts[-1]:
        beyond = tuple(r.episode for r, end in zip(records, starts[1:]) if end > declared)
        problem = f"declares {declared} steps but the dataset's meta.json records {int(starts[-1])}"
        report.damages.append(Damage(_name(storage_dir, _TENSORDICT_META), problem, beyond))
    sizes = {f.path: _size(storage_dir / f.path) for f in report.files}
    for f in report.files:
        expected, actual = f.rows * f.row_bytes, sizes[f.path]
        if actual != expected:
            short = [r.episode for r, end in zip(records, starts[1:]) if end * f.row_bytes > actual]
            problem = "is missing" if actual < 0 else f"is {actual} bytes"
            problem += f" but its {f.rows} steps of {f.row_bytes} bytes need {expected}"
            report.damages.append(Damage(_name(storage_dir, f.path), problem, tuple(short)))
    intact = {f.path: f for f in report.files}
    _check_rows(storage_dir, intact, records, starts, sizes, report)
    if checksums:
        _check_checksums(storage_dir, report.files, records, starts, sizes, report)
    return report


def _check_rows(storage_dir, files, records, starts, sizes, report: StorageReport) -> None:
    """Every episode's rows must carry its id and the steps 0 .. length-1."""
    for name in (keys.EPISODE, keys.STEP):
        f = files.get(name + _SUFFIX)
        if f is None:
            problem = f"is missing: the storage has no {name!r} column"
            report.damages.append(Damage(_name(storage_dir, name + _SUFFIX), problem))
            continue
        readable = min(max(sizes[f.path], 0) // f.row_bytes, int(starts[-1]))
        column = read_rows(storage_dir, [f], np.arange(readable)).get(f.key).reshape(-1).numpy()
        wrong = []
        for record, start in zip(records, starts):
            if start + record.length > readable:
                continue  # reported by the size check
            values = column[start : start + record.length]
            expected = record.episode if name == keys.EPISODE else np.arange(record.length)
            if not np.array_equal(values, np.broadcast_to(expected, values.shape)):
                wrong.append(record.episode)
        if wrong:
            problem = f"rows do not hold the recorded episodes' {name} values"
            report.damages.append(Damage(_name(storage_dir, f.path), problem, tuple(wrong)))


def _check_checksums(storage_dir, files, records, starts, sizes, report: StorageReport) -> None:
    by_path = {f.path: f for f in files}
    bad: dict[str, list[int]] = {}
    for record, start in zip(records, starts):
        if not record.checksums:
            continue
        for path in sorted(set(by_path) | set(record.checksums)):
            f = by_path.get(path)
            if f is not None and (start + record.length) * f.row_bytes > sizes[path]:
                continue  # reported by the size check
            recorded = record.checksums.get(path)
            found = None if f is None else episode_checksums(storage_dir, [f], start, record.length)
            if recorded is None or found is None or found[path] != recorded:
                bad.setdefault(path, []).append(record.episode)
    for path, episodes in bad.items():
        problem = (
            "content differs from the checksums recorded when the episodes were written"
            if path in by_path
            else "is recorded in the episodes' checksums but not in the storage layout"
        )
        report.damages.append(Damage(_name(storage_dir, path), problem, tuple(episodes)))


def read_rows(storage_dir: Path, files: Sequence[StoredFile], rows: np.ndarray) -> TensorDict:
    """Rows ``rows`` of ``files`` as an in-memory TensorDict, read without mapping a file
    writable (every row must lie within every file's real size)."""
    out = TensorDict({}, [len(rows)])
    for f in files:
        if len(rows) == 0:
            out.set(f.key, torch.empty((0, *f.shape[1:]), dtype=f.dtype))
            continue
        path = Path(storage_dir) / f.path
        table = np.memmap(path, np.uint8, "r", shape=(_size(path) // f.row_bytes, f.row_bytes))
        data = torch.from_numpy(np.ascontiguousarray(table[rows]))
        out.set(f.key, data.view(f.dtype).reshape(len(rows), *f.shape[1:]))
        del table  # unmaps the file
    return out


def _size(path: Path) -> int:
    """The file's size in bytes, -1 if it does not exist."""
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return -1


def _name(storage_dir: Path, path: str) -> str:
    """A storage file's path relative to the dataset folder (``storage/action.memmap``)."""
    return f"{storage_dir.name}/{path}"


def _ranges(ids: Sequence[int]) -> str:
    """``0-3, 7, 9-10`` for ids 0, 1, 2, 3, 7, 9, 10."""
    out, ids = [], sorted(ids)
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ", ".join(out)
