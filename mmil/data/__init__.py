"""Demonstrations on disk: a TorchRL ``LazyMemmapStorage`` of flat steps plus a ``meta.json``.

Layout of a demonstration directory ``DIR``::

    DIR/meta.json     task, variant, image_size, control_hz, collection seed, format version and
                      one record per stored episode (:mod:`mmil.data.meta`)
    DIR/storage/      LazyMemmapStorage whose ``scratch_dir`` is this folder
                      (:mod:`mmil.data.storage`)
    DIR/masks/<hash>/ tracked task masks (:func:`mmil.transforms.compute_masks`)
    DIR/.lock         held by the one writer (collection, repair)

Modules, in the order data flows: :mod:`~mmil.data.collection` (scripted experts ->
:func:`~mmil.data.collection.collect`; the one module here that imports the simulation, so it is
not imported by ``import mmil.data``), :mod:`~mmil.data.writer` (:class:`DemoWriter`, crash-safe appends),
:mod:`~mmil.data.meta` and :mod:`~mmil.data.storage` (the two halves of a dataset),
:mod:`~mmil.data.integrity` (file sizes, rows, CRC-32), :mod:`~mmil.data.verify` (damage report
and repair, ``python -m mmil.data verify DIR [--repair]``), :mod:`~mmil.data.dataset`
(:func:`load_demos` for training).

Every open checks the storage files' sizes, the episode rows and the checksums first and refuses
a damaged dataset with a :class:`~mmil.errors.DatasetError` that names the files and the episodes
affected; nothing here ever grows or zero-fills a file it reads.
"""

from mmil.data.dataset import DemoDataset, load_demos
from mmil.data.meta import FORMAT_VERSION, META_FILE, DemoMeta, StoredEpisode, read_meta
from mmil.data.meta import write_meta_atomic
from mmil.data.storage import STORAGE_DIR, lock_dataset
from mmil.data.verify import format_report, verify_demos
from mmil.data.writer import NEXT_FLAGS, DemoWriter, check_same_dataset

__all__ = [
    "FORMAT_VERSION",
    "META_FILE",
    "NEXT_FLAGS",
    "STORAGE_DIR",
    "DemoDataset",
    "DemoMeta",
    "DemoWriter",
    "StoredEpisode",
    "check_same_dataset",
    "format_report",
    "load_demos",
    "lock_dataset",
    "read_meta",
    "verify_demos",
    "write_meta_atomic",
]
