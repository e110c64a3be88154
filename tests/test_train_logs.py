"""Tests of mmil.trainers.logs: one CSV row per step across a resume, rows on disk at checkpoints."""

from __future__ import annotations

import os

from mmil.trainers.logs import flush_logger, make_logger, read_scalar_csv, truncate_logs


def test_truncate_drops_the_rows_after_the_step_in_every_scalar(tmp_path):
    logger = make_logger("csv", tmp_path)
    for step in range(1, 6):
        logger.log_scalar("loss", 1.0 / step, step=step)
        logger.log_scalar("success/id", 0.5, step=step)
    flush_logger(logger)
    changed = truncate_logs(tmp_path, 3)
    assert sorted(p.name for p in changed) == ["id.csv", "loss.csv"]
    assert [s for s, _ in read_scalar_csv(tmp_path, "loss")] == [1, 2, 3]
    assert [s for s, _ in read_scalar_csv(tmp_path, "success/id")] == [1, 2, 3]
    assert truncate_logs(tmp_path, 3) == []  # nothing left to drop


def test_truncate_of_a_run_without_logs_does_nothing(tmp_path):
    assert truncate_logs(tmp_path, 0) == []


def test_flush_puts_every_row_on_disk(tmp_path, monkeypatch):
    synced = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd)))
    logger = make_logger("csv", tmp_path)
    logger.log_scalar("loss", 0.5, step=1)
    flush_logger(logger)
    assert synced and (tmp_path / "logs" / "scalars" / "loss.csv").read_text() == "1,0.5\n"
    flush_logger(None)  # ranks without a logger
