"""The scripts in examples/ run as documented."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_compose_transforms_example_writes_its_preview(tmp_path):
    out = tmp_path / "compose.png"
    result = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "compose_transforms.py"), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "replay-buffer sample: torch.Size([4])" in result.stdout
    assert out.stat().st_size > 1000


@pytest.mark.slow
def test_own_data_example_imports_trains_evaluates_in_its_env_and_exports(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "own_data.py"),
            "--work",
            str(tmp_path),
            "--steps",
            "4",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "masks: {'observation/top/mask': (30, 1, 48, 64)" in result.stdout
    # The default recipe (AM + Mask) with its masks tracked from the example's own detector in
    # the toy env; the cameras in brackets are not the built-in robot's.
    assert "| am+mask [top,wrist] | 100.0 [43.9, 100.0] (3/3) | 5.0 |" in result.stdout
    assert "exported LeRobot v3.0: 3 episodes, 30 frames" in result.stdout
    assert (tmp_path / "run" / "policy.pt").is_file()


@pytest.mark.slow
def test_serve_robot_example_retraces_the_in_process_evaluation(tmp_path):
    import torch

    from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy

    torch.manual_seed(0)
    extra = {"task": "pick_bottle_from_shelf", "image_size": [28, 36], "aug": "fractal"}
    cfg = PolicyConfig.preset("smoke", method="am", proprio_dim=9, extra=extra)
    path = save_policy(tmp_path / "policy.pt", DiffusionPolicy(cfg))
    command = [sys.executable, str(ROOT / "examples" / "serve_robot.py"), "--server", str(path)]
    options = ["--trials", "2", "--max-steps", "8", "--refill-at", "0", "--compare"]
    result = subprocess.run(
        [*command, *options, "--out", str(tmp_path / "out.json")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "served, synchronous:" in result.stdout
    assert "the same outcome on 2 of 2 trials" in result.stdout
    assert (tmp_path / "out.json").stat().st_size > 100
