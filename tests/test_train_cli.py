"""``python -m mmil.train`` end to end in subprocesses: smoke run, resume after kill -9, DDP, errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mmil.trainers import checkpoint as ckpt

from mmil.policies import load_policy
from mmil.train import main

REPO = Path(__file__).resolve().parents[1]
# Small and single-threaded so that several processes fit on two cores.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
SMOKE = ["--preset", "smoke", "--num-threads", "1", "--no-progress", "--no-final-eval"]


def _train(args, cwd, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mmil.train", *SMOKE, *args],
        cwd=cwd,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=300,
        **kwargs,
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    """Two collected smoke episodes (what the default run collects when its dataset is empty)."""
    out = tmp_path_factory.mktemp("demos") / "pick"
    from mmil.collect import collect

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
    assert ckpt.load_latest(run, ckpt.read_config(run))["step"] == 4
    policy = load_policy(run / "policy.pt")
    assert policy.config.method == "am"
    assert (run / "loss.png").stat().st_size > 0
    assert (run / "logs" / "scalars" / "loss.csv").read_text().count("\n") == 4


@pytest.mark.slow
def test_resume_after_kill_continues_step_count_and_optimiser_state(tmp_path, demos):
    args = ["--dataset-dir", str(demos), "--aug", "none", "--run-dir", str(tmp_path / "run")]
    long = ["--steps", "100000", "--checkpoint-every", "3", "--batch-size", "2"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mmil.train", *SMOKE, *args, *long],
        cwd=tmp_path,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 240
        while len(ckpt.list_checkpoints(tmp_path / "run")) < 2 and time.time() < deadline:
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stderr.read()[-3000:]}")
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    run = tmp_path / "run"
    before = ckpt.load_latest(run, ckpt.read_config(run))
    assert before["step"] >= 6 and before["step"] % 3 == 0
    target = before["step"] + 2
    result = _train(["--resume", str(run), "--steps", str(target)], cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    after = ckpt.load_latest(run, ckpt.read_config(run))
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
    state = ckpt.load_latest(run, ckpt.read_config(run))
    assert state["step"] == 4
    # Rank 0 alone wrote checkpoints: one file per checkpoint step, no rank suffixes.
    assert [p.name for p in ckpt.list_checkpoints(run)] == ["step_000002.pt", "step_000004.pt"]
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
    assert ckpt.load_latest(tmp_path / "b")["step"] == 4
