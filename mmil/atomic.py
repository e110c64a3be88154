"""Atomic file writes: a reader sees the old file or the new one, never half of either.

Every dataset, cache, checkpoint and report file of mmil goes through :func:`atomic_write`: the
bytes go to a hidden temp file in the destination's folder (same filesystem, so the rename is
atomic), are flushed and fsynced, the temp file is renamed over the destination with
``os.replace``, and the folder entry is fsynced. A process killed at any point leaves either the
previous file or the complete new one, plus at worst a stray hidden temp file.

Examples:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "meta.json"
    >>> atomic_write_json(path, {"task": "pick_bottle_from_shelf"})
    >>> path.read_text()
    '{\\n  "task": "pick_bottle_from_shelf"\\n}'
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def fsync_dir(directory: str | os.PathLike) -> None:
    """Flush a folder's entries (a rename inside it) to disk."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(
    path: str | os.PathLike, write: Callable[[IO[bytes]], Any], mode: int = 0o644
) -> Path:
    """Call ``write(file)`` on a temp file beside ``path``, then atomically rename it to ``path``.

    Args:
        path: destination; its folder is created if missing.
        write: writes the content into the binary file object it is given.
        mode: permission bits of the final file (``mkstemp`` would leave 0600).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Atomically replace ``path`` with ``text`` (UTF-8)."""
    data = text.encode()
    return atomic_write(path, lambda handle: handle.write(data))


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int = 2) -> Path:
    """Atomically replace ``path`` with ``obj`` as JSON."""
    return atomic_write_text(path, json.dumps(obj, indent=indent))
