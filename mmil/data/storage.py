"""The steps of a demonstration dataset: ``DIR/storage/``, a TorchRL ``LazyMemmapStorage``.

``DIR/storage/`` is the ``scratch_dir`` of the storage, so dumping and loading never copy the
data (docs/CALIBRATION.md: dumping elsewhere copies the whole preallocated capacity). A storage is
rebuilt (grown, compacted, repaired) by :func:`rebuild_storage`, which swaps folders in an order
that a crash at any point can be recovered from (:func:`recover_storage`); every open checks the
files first (:mod:`mmil.data.integrity`). ``DIR/.lock`` is held by the one writer.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyMemmapStorage

from mmil.core.atomic import fsync_dir
from mmil.data.integrity import StorageReport, check_storage
from mmil.data.meta import META_FILE, DemoMeta, read_meta
from mmil.errors import DatasetError
from mmil.core.locks import DirectoryLock

STORAGE_DIR = "storage"
#: Caches of tracked task masks beside the demos: ``DIR/masks/<key>/params.json`` and
#: ``DIR/masks/<key>/steps/`` (written by :func:`mmil.transforms.compute_masks`, read by it and by
#: :mod:`mmil.data.describe`; the layout is the dataset folder's, so it is named here).
MASKS_DIR = "masks"
MASK_PARAMS_FILE = "params.json"
MASK_STEPS_DIR = "steps"
# Temporary folders of a storage rebuild (see rebuild_storage for the swap order).
_NEW_DIR = "storage.new"
_OLD_DIR = "storage.old"
#: The meta.json of an interrupted repair, committed once its storage is in place.
PENDING_META = ".meta.repair.json"
_log = logging.getLogger(__name__)


def valid_storage_dir(directory: Path) -> Path | None:
    """Folder holding the valid storage, also mid-rebuild (read-only: never repairs anything).

    The rebuild renames ``storage -> storage.old`` only once ``storage.new`` is complete, so if
    ``storage`` is missing while ``storage.old`` exists, ``storage.new`` is the valid copy.
    """
    if (directory / STORAGE_DIR).is_dir():
        return directory / STORAGE_DIR
    if (directory / _OLD_DIR).is_dir() and (directory / _NEW_DIR).is_dir():
        return directory / _NEW_DIR
    return None


def recover_storage(directory: Path) -> None:
    """Finish or undo a storage rebuild or repair that a crash interrupted (writers only)."""
    if not (directory / STORAGE_DIR).is_dir() and (directory / _OLD_DIR).is_dir():
        if (directory / _NEW_DIR).is_dir():
            os.replace(directory / _NEW_DIR, directory / STORAGE_DIR)
        else:
            os.replace(directory / _OLD_DIR, directory / STORAGE_DIR)
    for stale in (_NEW_DIR, _OLD_DIR):
        shutil.rmtree(directory / stale, ignore_errors=True)
    pending = directory / PENDING_META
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


def check_steps(directory: Path, storage_dir: Path, meta: DemoMeta) -> StorageReport:
    """Check the storage against ``meta`` (:mod:`mmil.data.integrity`); refuse it if damaged.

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


def load_steps(directory: Path, storage_dir: Path, meta: DemoMeta) -> TensorDictBase:
    """Memory-mapped view of the steps ``meta`` records (no copy), checked before mapping."""
    check_steps(directory, storage_dir, meta)
    try:
        steps = TensorDict.load_memmap(storage_dir)
    except Exception as err:  # tensordict raises several types on damaged folders
        raise DatasetError(f"corrupt storage in '{storage_dir}': {err!r}") from err
    return steps[: meta.num_steps]


def open_steps(directory: Path) -> tuple[DemoMeta, TensorDictBase]:
    """The dataset's ``meta.json`` and a memory-mapped view of its steps, checked before mapping.

    Raises:
        DatasetError: no dataset, no episodes yet, no storage folder, or a damaged storage.
    """
    meta = read_meta(directory)
    if meta.num_episodes == 0:
        raise DatasetError(f"the dataset in '{directory}' holds no episodes yet")
    storage_dir = valid_storage_dir(directory)
    if storage_dir is None:
        raise DatasetError(f"'{directory}' has {META_FILE} but no {STORAGE_DIR}/ folder")
    return meta, load_steps(directory, storage_dir, meta)


def rebuild_storage(directory: Path, steps: TensorDictBase, capacity: int) -> LazyMemmapStorage:
    """Copy ``steps`` into a new storage of ``capacity`` at ``DIR/storage``, crash-safely.

    Order: fill ``storage.new`` completely, rename ``storage -> storage.old``, rename
    ``storage.new -> storage``, delete ``storage.old``; :func:`recover_storage` and
    :func:`valid_storage_dir` understand every intermediate state.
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
