"""Tests of mmil.trainers.logs: one CSV row per step across a resume, rows on disk at checkpoints."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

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


def test_a_tracker_logs_beside_the_csv_log_which_the_loss_plot_keeps(tmp_path, monkeypatch):
    pytest.importorskip("mlflow", reason="the mlflow extra (pip install 'mmil[mlflow]') is missing")
    from mmil.trainers.logs import FanOutLogger, flush_logger, make_logger, read_scalar_csv

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # the default store beside the run
    run = tmp_path / "run-a"
    logger = make_logger("mlflow", run, group="regions-pick", config={"lr": 0.1, "method": "am"})
    assert isinstance(logger, FanOutLogger)
    logger.log_scalar("loss", 0.5, step=1)
    logger.log_scalar("loss", 0.25, step=2)
    flush_logger(logger)
    assert read_scalar_csv(run, "loss") == [(1, 0.5), (2, 0.25)]
    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.end_run()
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (experiment,) = [e for e in client.search_experiments() if e.name == "regions-pick"]
    (found,) = client.search_runs([experiment.experiment_id])
    assert found.data.params == {"lr": "0.1", "method": "am"}
    assert [m.value for m in client.get_metric_history(found.info.run_id, "loss")] == [0.5, 0.25]
    assert found.data.tags["mlflow.runName"] == "run-a"


def test_wandb_offline_keeps_the_run_and_its_config_on_this_machine(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="the wandb extra (pip install 'mmil[wandb]') is missing")
    from mmil.trainers.logs import make_logger

    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run = tmp_path / "run-b"
    logger = make_logger("wandb", run, group="regions-pick", config={"lr": 0.1})
    logger.log_scalar("loss", 0.5, step=1)
    session = logger.loggers[1].experiment  # the W&B run
    assert session.config["lr"] == 0.1 and session.group == "regions-pick"
    assert session.name == "run-b"
    import wandb

    wandb.finish()
    (offline,) = (run / "logs" / "wandb").glob("offline-run-*")
    (record,) = offline.glob("*.wandb")
    assert b"regions-pick" in record.read_bytes()  # what wandb sync would upload


def test_a_tracker_without_its_package_is_refused_naming_the_extra(monkeypatch):
    import importlib.util

    from mmil.errors import ConfigError
    from mmil.trainers.logs import make_logger

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda n: None if n == "wandb" else real(n))
    with pytest.raises(ConfigError, match=r"pip install 'mmil\[wandb\]'\) or use --logger csv"):
        make_logger("wandb", Path("/tmp/mmil-no-wandb"))
