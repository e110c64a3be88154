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
    assert "| AM + Aug (proposal) | 100.0 [43.9, 100.0] (3/3) | 5.0 |" in result.stdout
    assert "exported LeRobot v3.0: 3 episodes, 30 frames" in result.stdout
    assert (tmp_path / "run" / "policy.pt").is_file()
