"""``python -m mmil.train`` end to end: smoke run, resume after kill -9 / SIGTERM / from another
working directory, the run-directory lock, DDP, errors."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from mmil.config import layout
from mmil.config.migrate import flat_layout
from mmil.config.train_config import TrainConfig
from mmil.core.locks import DirectoryLock
from mmil.policies import load_policy
from mmil.train import main
from mmil.trainers import training_state as ckpt
from mmil.trainers.timing import read_sessions
from mmil.trainers.trainer import Trainer

REPO = Path(__file__).resolve().parents[1]
# Small and single-threaded so that several processes fit on two cores.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
SMOKE = ["--preset", "smoke", "--num-threads", "1", "--no-progress", "--no-final-eval"]


def _train(args, cwd, env=None, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mmil.train", *SMOKE, *args],
        cwd=cwd,
        env=env or ENV,
        capture_output=True,
        text=True,
        timeout=300,
        **kwargs,
    )


def _start_training(args, cwd) -> subprocess.Popen:
    """A training subprocess (stderr piped, for the failure message)."""
    return subprocess.Popen(
        [sys.executable, "-m", "mmil.train", *SMOKE, *args],
        cwd=cwd,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """Two collected smoke episodes (what the default run collects when its dataset is empty)."""
    out = tmp_path_factory.mktemp("demos") / "pick"
    from mmil.data.collection import collect

    collect("pick_bottle_from_shelf", episodes=2, out=out, image_size=(28, 36), progress=False)
    return out


def test_smoke_run_collects_masks_trains_checkpoints_and_loads(tmp_path):
    # No --dataset-dir: the default directory (relative to cwd) is empty, so it is collected.
    result = _train(
        ["--aug", "fractal", "--aug-mode", "online", "--run-dir", "run", "--steps", "4"],
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    data_dir = tmp_path / "data" / "pick_bottle_from_shelf-id-28x36"
    assert json.loads((data_dir / "meta.json").read_text())["num_steps"] > 0
    assert any((data_dir / "masks").iterdir())
    run = tmp_path / "run"
    assert ckpt.load_latest_checkpoint(run, layout.read_config(run))["step"] == 4
    policy = load_policy(run / "policy.pt")
    assert policy.config.method == "am"
    assert (run / "loss.png").stat().st_size > 0
    assert (run / "logs" / "scalars" / "loss.csv").read_text().count("\n") == 4
    (session,) = read_sessions(run)
    assert (session["status"], session["steps"]) == ("finished", [0, 4])
    assert session["total_s"] >= sum(session["phases_s"].values()) > 0


@pytest.mark.slow
def test_resume_after_kill_continues_step_count_and_optimiser_state(tmp_path, demos):
    args = ["--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(tmp_path / "run")]
    long = ["--steps", "100000", "--checkpoint-every", "3", "--batch-size", "2"]
    proc = _start_training([*args, *long], cwd=tmp_path)
    try:
        deadline = time.time() + 240
        while len(layout.list_checkpoints(tmp_path / "run")) < 2 and time.time() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stderr.read()[-3000:]}")
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    run = tmp_path / "run"
    before = ckpt.load_latest_checkpoint(run, layout.read_config(run))
    assert before["step"] >= 6 and before["step"] % 3 == 0
    target = before["step"] + 2
    result = _train(["--resume", str(run), "--steps", str(target)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    after = ckpt.load_latest_checkpoint(run, layout.read_config(run))
    assert after["step"] == target
    # AdamW's step counter continued from the checkpoint instead of starting again.
    states = after["optimizer"]["state"].values()
    assert all(int(s["step"]) == target for s in states)
    assert after["scheduler"]["last_epoch"] == target


def test_resume_with_another_method_is_refused(tmp_path, demos, capsys):
    run = tmp_path / "run"
    assert main([*SMOKE, "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]) == 0
    assert main(["--resume", str(run), "--method", "original"]) == 2
    assert "method: 'am' -> 'original'" in capsys.readouterr().err
    # A fresh run into the same directory would mix two runs' checkpoints.
    assert main([*SMOKE, "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]) == 2
    assert "--resume" in capsys.readouterr().err


def test_missing_dataset_is_a_clear_error(tmp_path, capsys):
    code = main([*SMOKE, "--dataset-dir", str(tmp_path / "nowhere"), "--run-dir", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err
    assert "nowhere" in err and "python -m mmil.collect" in err


def test_unknown_method_exits_with_the_valid_choices(capsys):
    assert main(["--method", "foo"]) == 2
    assert "Valid choices: original, vib_h, vib_f, vib_hf, am" in capsys.readouterr().err


def test_help_lists_flags_with_their_docs(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "--ema-max-decay" in out and "Total gradient steps" in out
    assert "--policy-down-dims" in out


@pytest.mark.slow
def test_two_process_gloo_ddp_smoke_run(tmp_path, demos):
    run = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
         "--master-port", "29517", "-m", "mmil.train", *SMOKE, "--device", "cpu",
         "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run), "--steps", "4"],
        cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    state = ckpt.load_latest_checkpoint(run, layout.read_config(run))
    assert state["step"] == 4
    # Rank 0 alone wrote checkpoints: one file per checkpoint step, no rank suffixes.
    assert [p.name for p in layout.list_checkpoints(run)] == ["step_000002.pt", "step_000004.pt"]
    assert torch.isfinite(
        torch.tensor(
            float((run / "logs" / "scalars" / "loss.csv").read_text().split()[-1].split(",")[1])
        )
    )


@pytest.mark.slow
def test_offline_augmented_copies_are_written_once_and_reused(tmp_path, demos):
    args = [*SMOKE, "--dataset-dir", str(demos), "--aug", "fractal", "--aug-mode", "offline"]
    assert main([*args, "--run-dir", str(tmp_path / "a")]) == 0
    (copies,) = (demos / "augmented").iterdir()
    stamp = copies.stat().st_mtime_ns
    assert main([*args, "--run-dir", str(tmp_path / "b")]) == 0
    assert copies.stat().st_mtime_ns == stamp
    assert ckpt.load_latest_checkpoint(tmp_path / "b")["step"] == 4


def test_second_training_or_resume_into_a_run_directory_in_use_is_refused(tmp_path, demos, capsys):
    run = tmp_path / "run"
    args = [*SMOKE, "--dataset-dir", str(demos), "--aug", "none"]
    assert main([*args, "--run-dir", str(run), "--steps", "2"]) == 0
    with DirectoryLock(run, "run directory"):  # what a running training holds
        assert main([*args, "--run-dir", str(run)]) == 2
        assert "is being written by another process (pid" in capsys.readouterr().err
        assert main(["--resume", str(run), "--steps", "4"]) == 2
        assert "is being written by another process" in capsys.readouterr().err
    assert main(["--resume", str(run), "--steps", "4", "--no-progress"]) == 0


def test_sigterm_checkpoints_the_step_reached_and_resume_logs_every_step_once(
    tmp_path, demos, monkeypatch, capsys
):
    run = tmp_path / "run"
    real = Trainer._optimise

    def optimise_then_sigterm(self, batch):
        out = real(self, batch)
        if self.step == 2:  # during step 3
            signal.raise_signal(signal.SIGTERM)
        return out

    monkeypatch.setattr(Trainer, "_optimise", optimise_then_sigterm)
    args = [*SMOKE, "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]
    assert main([*args, "--steps", "50", "--checkpoint-every", "100"]) == 128 + signal.SIGTERM
    assert "stopped by SIGTERM at step 3 of 50" in capsys.readouterr().err
    assert [p.name for p in layout.list_checkpoints(run)] == ["step_000003.pt"]
    monkeypatch.undo()
    loss = run / "logs" / "scalars" / "loss.csv"
    # Rows a kill -9 would leave behind: logged after the checkpoint, redone on resume.
    loss.write_text(loss.read_text() + "4,9.0\n5,9.0\n")
    assert main(["--resume", str(run), "--steps", "5", "--no-progress"]) == 0
    steps = [int(line.split(",")[0]) for line in loss.read_text().splitlines()]
    assert steps == [1, 2, 3, 4, 5]
    assert "9.0" not in loss.read_text()
    # Each session's wall time is recorded, the interrupted one too.
    sessions = read_sessions(run)
    assert [(s["status"], s["resumed"], s["steps"]) for s in sessions] == [
        ("interrupted", False, [0, 3]),
        ("finished", True, [3, 5]),
    ]
    assert set(sessions[1]["phases_s"]) == {"data", "training"}  # --no-final-eval


def test_resume_and_eval_work_from_another_working_directory(tmp_path, demos, monkeypatch):
    start, elsewhere = tmp_path / "start", tmp_path / "elsewhere"
    start.mkdir()
    elsewhere.mkdir()
    monkeypatch.chdir(start)
    relative = os.path.relpath(demos, start)
    args = [*SMOKE, "--dataset-dir", relative, "--aug", "none", "--run-dir", "run", "--steps", "2"]
    assert main(args) == 0
    saved = flat_layout(layout.read_config(start / "run"))  # the fields by their short names
    assert saved["dataset_dir"] == str(demos) and saved["run_dir"] == str(start / "run")
    monkeypatch.chdir(elsewhere)
    assert main(["--resume", str(start / "run"), "--steps", "4", "--dataset-dir", str(demos)]) == 0
    assert ckpt.load_latest_checkpoint(start / "run")["step"] == 4
    assert not (elsewhere / "data").exists()  # nothing collected here
    from mmil.eval import main as eval_main

    run = os.path.relpath(start / "run", elsewhere)
    assert (
        eval_main(["--checkpoint", run, "--variants", "id", "--episodes", "1", "--max-steps", "2"])
        == 0
    )
    assert (start / "run" / "eval" / "results.json").is_file()


def test_resume_of_a_run_with_a_relative_dataset_dir_elsewhere_is_a_clear_error(
    tmp_path, demos, monkeypatch, capsys
):
    run = tmp_path / "run"
    assert main([*SMOKE, "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]) == 0
    config = json.loads((run / "config.json").read_text())
    config["data"]["dataset_dir"] = "data/demos"  # as runs before absolute paths stored it
    (run / "config.json").write_text(json.dumps(config))
    monkeypatch.chdir(tmp_path)
    assert main(["--resume", str(run), "--steps", "6"]) == 2
    err = capsys.readouterr().err
    assert "relative to the folder training started in" in err
    assert not (tmp_path / "data").exists()  # a resume never collects new demonstrations


def test_resume_with_an_ill_typed_config_names_the_file_and_field(tmp_path, demos, capsys):
    run = tmp_path / "run"
    assert main([*SMOKE, "--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]) == 0
    config = json.loads((run / "config.json").read_text())
    config["optim"]["steps"] = "ten"
    (run / "config.json").write_text(json.dumps(config))
    assert main(["--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert "config.json is not a valid run config" in err and "steps must be an int" in err


def test_unwritable_run_dir_and_a_damaged_dataset_are_clear_errors(tmp_path, demos, capsys):
    assert main([*SMOKE, "--dataset-dir", str(demos), "--run-dir", "/proc/mmil-run"]) == 2
    assert "--run-dir '/proc/mmil-run' cannot be created or written" in capsys.readouterr().err
    damaged = tmp_path / "damaged"
    shutil.copytree(demos, damaged)
    with open(damaged / "storage" / "action.memmap", "r+b") as handle:
        handle.truncate(100)
    args = [
        *SMOKE,
        "--dataset-dir",
        str(damaged),
        "--aug",
        "none",
        "--run-dir",
        str(tmp_path / "r"),
    ]
    assert main(args) == 2
    assert "storage/action.memmap is 100 bytes" in capsys.readouterr().err
    assert (damaged / "storage" / "action.memmap").stat().st_size == 100


def test_batch_larger_than_the_dataset_warns(demos, caplog):
    from mmil.trainers.pipeline import open_demos

    cfg = TrainConfig.preset("smoke", dataset_dir=str(demos), batch_size=5000)
    with caplog.at_level("WARNING", logger="mmil.trainers.pipeline"):
        _, steps = open_demos(demos, cfg)
    assert f"--batch-size 5000 exceeds the {steps} steps of the 2 training episodes" in caplog.text


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_from_outside_checkpoints_before_the_process_exits(tmp_path, demos, sig):
    run = tmp_path / "run"
    args = ["--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(run)]
    long = ["--steps", "300", "--checkpoint-every", "1000", "--batch-size", "2"]
    proc = _start_training([*args, *long], cwd=tmp_path)
    loss = run / "logs" / "scalars" / "loss.csv"
    deadline = time.time() + 240
    while not (loss.is_file() and loss.read_text().count("\n") >= 3) and time.time() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"training exited early: {proc.stderr.read()[-3000:]}")
        time.sleep(0.2)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, err[-3000:]
    assert "Traceback" not in err and f"stopped by {sig.name}" in err
    state = ckpt.load_latest_checkpoint(run, layout.read_config(run))
    rows = [int(line.split(",")[0]) for line in loss.read_text().splitlines()]
    assert 3 <= state["step"] < 300  # the step it was stopped at, not a periodic checkpoint
    assert rows == list(range(1, state["step"] + 1))  # the checkpoint holds every logged step


def test_resume_on_a_dataset_changed_since_the_run_started_is_refused_unless_asked(
    tmp_path, demos, capsys
):
    import shutil

    from mmil.data.collection import collect

    data, run = tmp_path / "demos", tmp_path / "run"
    shutil.copytree(demos, data)
    assert main([*SMOKE, "--dataset-dir", str(data), "--aug", "none", "--run-dir", str(run)]) == 0
    assert json.loads((run / layout.DATASET_FILE).read_text())["episodes"] == 2
    collect("pick_bottle_from_shelf", episodes=3, out=data, image_size=(28, 36), progress=False)
    assert main(["--resume", str(run), "--steps", "6"]) == 2
    err = capsys.readouterr().err
    assert "changed since the run started (episodes: 2 -> 3; steps:" in err
    assert "--resume-on-changed-data" in err
    assert main(["--resume", str(run), "--steps", "6", "--resume-on-changed-data"]) == 0
    assert json.loads((run / layout.DATASET_FILE).read_text())["episodes"] == 3
    assert main(["--resume-on-changed-data"]) == 2
    assert "give --resume RUN_DIR too" in capsys.readouterr().err


@pytest.mark.slow
def test_a_run_logged_to_mlflow_carries_its_config_losses_and_group(tmp_path, demos):
    pytest.importorskip("mlflow", reason="the mlflow extra (pip install 'mmil[mlflow]') is missing")
    pytest.importorskip(
        "omegaconf", reason="the mlflow extra (pip install 'mmil[mlflow]') is missing"
    )
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = ["--data", str(demos), "--aug", "none", "--run-dir", str(tmp_path / "run")]
    args += ["--steps", "4", "--log-every", "1", "--logger", "mlflow", "--log-group", "grid-a"]
    result = _train(args, cwd=tmp_path, env={**ENV, "MLFLOW_TRACKING_URI": store})
    assert result.returncode == 0, result.stderr[-3000:]
    from mlflow.tracking import MlflowClient

    client = MlflowClient(store)
    (experiment,) = [e for e in client.search_experiments() if e.name == "grid-a"]
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.data.params["policy.method"] == "am" and run.data.params["steps"] == "4"
    assert len(client.get_metric_history(run.info.run_id, "loss")) == 4
    assert (tmp_path / "run" / "logs" / "scalars" / "loss.csv").is_file()  # the CSV log stays
