"""Tests of mmil.locks: one writer per folder, refusals that name the holder, no stale locks."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from mmil.errors import DatasetError, LockedError
from mmil.locks import LOCK_FILE, DirectoryLock

_HOLD = "import sys, time; from mmil.locks import DirectoryLock; l = DirectoryLock(sys.argv[1], 'x'); print('held', flush=True); time.sleep(60)"


def test_second_lock_is_refused_naming_the_folder_and_the_holder_pid(tmp_path):
    held = f"run directory '{tmp_path}'.*pid {os.getpid()}"
    with DirectoryLock(tmp_path, "run directory"), pytest.raises(LockedError, match=held):
        DirectoryLock(tmp_path, "run directory")
    DirectoryLock(tmp_path, "run directory").release()  # free again after the with block


def test_refusal_raises_the_requested_error_class_with_the_advice(tmp_path):
    with DirectoryLock(tmp_path, "dataset"), pytest.raises(DatasetError, match="try later"):
        DirectoryLock(tmp_path, "dataset", error=DatasetError, advice="try later")


def test_creates_the_folder_and_release_is_idempotent(tmp_path):
    lock = DirectoryLock(tmp_path / "new", "run directory")
    assert (tmp_path / "new" / LOCK_FILE).is_file() and lock.held
    lock.release()
    lock.release()
    assert not lock.held


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(LockedError, match=f"pid {holder.pid}"):
            DirectoryLock(tmp_path, "x")
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    DirectoryLock(tmp_path, "x").release()


def test_wait_blocks_until_the_holder_releases(tmp_path):
    import threading

    held = DirectoryLock(tmp_path, "records folder")
    got = threading.Event()

    def second():
        with DirectoryLock(tmp_path, "records folder", wait=True):
            got.set()

    thread = threading.Thread(target=second)
    thread.start()
    assert not got.wait(0.3)  # refused without wait; with it, still waiting
    held.release()
    assert got.wait(5)
    thread.join()
