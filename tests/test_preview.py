"""Tests of ``python -m mmil.preview``: the grid it writes and the inputs it refuses."""

from __future__ import annotations

import cv2
import pytest
from _mask_scenes import blob_tensordict

import mmil.transforms.preview as preview_module
from mmil.preview import main

CAMS = ("head", "in_hand")


@pytest.fixture
def fake_episode(monkeypatch):
    """A 24-step synthetic episode instead of an expert rollout (the blob is the bottle's blue)."""
    monkeypatch.setattr(
        preview_module, "expert_episode", lambda *a, **k: blob_tensordict(CAMS, steps=24)
    )


def test_writes_a_grid_with_one_row_per_step(tmp_path, fake_episode, capsys):
    out = tmp_path / "p.png"
    assert main(["--steps", "0", "23", "--scale", "1", "--out", str(out)]) == 0
    grid = cv2.imread(str(out))
    assert grid.shape[0] == 18 + 2 * 48  # header plus two rows of 48-pixel frames
    assert "2 steps of a 24-step episode" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("flags", "match"),
    [
        (["--task", "nope"], "unknown task 'nope'. Valid choices: pick_bottle_from_shelf"),
        (["--variant", "nope"], "unknown variant of pick_bottle_from_shelf 'nope'"),
        (["--out", "/proc/mmil.png"], "--out '/proc/mmil.png': its folder cannot be created"),
        (["--steps", "-1"], "--steps must be >= 0, got [-1]"),
        (["--steps", "9999"], "--steps [9999] lie outside the 24-step episode; valid steps: 0..23"),
        (["--seed", "-1"], "need --seed >= 0 and --scale >= 1"),
        (["--tracker", "kalman"], "tracker 'kalman' is not a valid spec. Valid forms: flow"),
        (["--detector", "color:"], "detector 'color:' names no prompt"),
        (["--colour-p", "2"], "MaskedColourShift: p=2.0 is out of range [0, 1]"),
    ],
)
def test_bad_inputs_exit_2_on_stderr(tmp_path, fake_episode, capsys, flags, match):
    out = tmp_path / "p.png"
    assert main(["--out", str(out), *flags]) == 2
    captured = capsys.readouterr()
    assert match in captured.err and not captured.out
    assert not out.exists()


def test_the_same_colour_mask_variant_and_a_chosen_detector_are_accepted(tmp_path, fake_episode):
    out = tmp_path / "p.png"
    flags = ["--variant", "lookalike_blue", "--detector", "color:blue bottle", "--out", str(out)]
    assert main([*flags, "--tracker", "flow:grabcut", "--steps", "0", "5"]) == 0
    assert out.is_file()


def test_colour_shift_changes_the_augmented_column_only(tmp_path, fake_episode):
    plain, shifted = tmp_path / "plain.png", tmp_path / "shifted.png"
    assert main(["--steps", "0", "--scale", "1", "--out", str(plain)]) == 0
    assert main(["--steps", "0", "--scale", "1", "--colour-p", "1", "--out", str(shifted)]) == 0
    a, b = cv2.imread(str(plain)), cv2.imread(str(shifted))
    width = a.shape[1] // 6  # per camera: image, mask, augmented
    differs = [
        (a[18:, i * width : (i + 1) * width] != b[18:, i * width : (i + 1) * width]).any()
        for i in range(6)
    ]
    assert differs == [False, False, True, False, False, True]
