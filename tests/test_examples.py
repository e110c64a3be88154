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
