"""Exclusive folder locks: one writer per demonstration dataset or training run directory.

The lock is ``flock`` on ``DIR/.lock``: advisory, and released by the kernel when its holder
exits however it exits, so a crash or ``kill -9`` never leaves a stale lock behind. The holder
writes its pid into the file so that a refused process can say who holds it.

Examples:
    >>> import tempfile
    >>> folder = tempfile.mkdtemp()
    >>> with DirectoryLock(folder, "run directory"):
    ...     DirectoryLock(folder, "run directory")
    Traceback (most recent call last):
    ...
    mmil.errors.LockedError: run directory '...' is being written by another process (pid ...); ...
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from mmil.errors import LockedError, MmilError

LOCK_FILE = ".lock"


class DirectoryLock:
    """Holds ``DIR/.lock`` exclusively until :meth:`release` or the end of a ``with`` block.

    Args:
        directory: the folder (created if missing).
        what: what the folder is, for the refusal's message (``"run directory"``).
        error: the exception raised when another process holds the lock.
        advice: appended to the refusal's message (what to do instead).
        wait: block until the holder releases the lock instead of refusing (for short critical
            sections, such as merging a record into a shared file).

    Raises:
        LockedError: (or ``error``) another process holds the lock; the message names the
            folder and the holder's pid.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        what: str,
        *,
        error: type[MmilError] = LockedError,
        advice: str = "wait for it to finish or choose another folder",
        wait: bool = False,
    ) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        # "a+" does not truncate: the holder's pid stays readable for the refusal below.
        self._handle = open(self.directory / LOCK_FILE, "a+")  # noqa: SIM115 (held until release)
        try:
            fcntl.flock(self._handle, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            self._handle.seek(0)
            holder = self._handle.read().strip() or "unknown"
            self._handle.close()
            raise error(
                f"{what} '{directory}' is being written by another process (pid {holder}); {advice}"
            ) from err
        self._handle.seek(0)
        self._handle.truncate()
        self._handle.write(str(os.getpid()))
        self._handle.flush()

    @property
    def held(self) -> bool:
        """Whether this object still holds the lock."""
        return not self._handle.closed

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self._handle.closed:
            return
        fcntl.flock(self._handle, fcntl.LOCK_UN)
        self._handle.close()

    def __enter__(self) -> DirectoryLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
