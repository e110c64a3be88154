"""Test-time background masks of the rollouts: modes, the worker env's transforms, the records."""

from __future__ import annotations

import pytest
import torch

from mmil.envs import make_env
from mmil.errors import ConfigError
from mmil.evaluation.input_masks import InputMasking, masking_transforms, resolve_input_masks
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.evaluation.rollout import worker_env
from mmil.keys import CAMERAS, gt_mask_key, mask_key, rgb_key, robot_mask_key

PICK = "pick_bottle_from_shelf"
SIZE = (48, 64)


def test_auto_masks_the_runs_trained_on_masked_backgrounds_only():
    assert resolve_input_masks("auto", "mask") == "tracked"
    assert resolve_input_masks("auto", "fractal") == "none"
    assert resolve_input_masks("auto", "none") == "none"
    assert resolve_input_masks("gt", "none") == "gt"
    assert resolve_input_masks("none", "mask") == "none"


def test_refuses_an_unknown_mode_naming_the_choices():
    with pytest.raises(ConfigError, match="tracked"):
        resolve_input_masks("sam", "mask")
    with pytest.raises(ConfigError, match="gt"):
        InputMasking("auto", PICK)


def _worker(mode: str | None, masks: bool = True):
    masking = None if mode is None else InputMasking(mode, PICK)
    kwargs = dict(task=PICK, variant="id", image_size=SIZE, seed=0, masks=masks)
    return worker_env(make_env, kwargs, [3], "t", None, CAMERAS, masking)


@pytest.mark.parametrize("mode", ["gt", "tracked"])
def test_the_worker_env_blacks_out_all_but_the_task_objects_and_the_robot(mode):
    plain, masked = _worker(None), _worker(mode)
    try:
        a, b = plain.reset(), masked.reset()
        for cam in CAMERAS:
            kept = a[gt_mask_key(cam)] | a[robot_mask_key(cam)]
            if mode == "tracked":
                kept = b[mask_key(cam)] | b[robot_mask_key(cam)]
            image, original = b[rgb_key(cam)], a[rgb_key(cam)]
            keep = kept.expand_as(image)
            assert torch.equal(image[keep], original[keep])  # the same trial, kept bit-exact
            assert int(image[~keep].max()) == 0
        # The head camera sees the bottle at t=0: tracking found it where the simulator has it.
        if mode == "tracked":
            found = b[mask_key("head")] & a[gt_mask_key("head")]
            assert found.sum() > 0.5 * a[gt_mask_key("head")].sum()
        step = masked.rand_step(b)["next"]
        assert int(step[rgb_key("head")][~(step[robot_mask_key("head")] | _kept(step, mode))
                                         .expand_as(step[rgb_key("head")])].max()) == 0  # fmt: skip
    finally:
        plain.close()
        masked.close()


def _kept(td, mode):
    return td[gt_mask_key("head")] if mode == "gt" else td[mask_key("head")]


def test_gt_masks_need_an_env_that_renders_them():
    env = make_env(PICK, "id", image_size=SIZE, seed=0, masks=False)
    try:
        with pytest.raises(ConfigError, match="valid input masks for it: tracked, none"):
            masking_transforms(InputMasking("gt", PICK), env, CAMERAS)
    finally:
        env.close()


def test_a_record_says_its_masks_and_older_records_read_as_unmasked():
    res = EvalResult(PICK, "am+mask", [VariantResult("id")], input_masks="tracked")
    assert EvalResult.from_dict(res.to_dict()).input_masks == "tracked"
    plain = EvalResult(PICK, "am", [VariantResult("id")]).to_dict()
    assert "input_masks" not in plain  # the committed records keep their layout
    assert EvalResult.from_dict(plain).input_masks == "none"


def test_another_tracker_for_the_test_time_masks_is_checked_and_recorded():
    from types import SimpleNamespace

    from mmil.evaluation.input_masks import run_masking

    masked = SimpleNamespace(aug="mask", task=PICK, detector="color", tracker="flow")
    assert run_masking("auto", masked, "flow:rigid") == InputMasking("tracked", PICK, "color",
                                                                     "flow:rigid")  # fmt: skip
    assert run_masking("auto", masked).tracker == "flow"
    with pytest.raises(ConfigError, match="input masks 'gt'; valid with --input-masks tracked"):
        run_masking("gt", masked, "flow:rigid")
    with pytest.raises(ConfigError, match="tracker 'flow:fast'"):
        run_masking("tracked", masked, "flow:fast")
    res = EvalResult(PICK, "am+mask", [VariantResult("id")], input_masks="tracked",
                     input_tracker="flow:rigid")  # fmt: skip
    assert EvalResult.from_dict(res.to_dict()).input_tracker == "flow:rigid"
    assert "input_tracker" not in EvalResult(PICK, "am", [VariantResult("id")]).to_dict()
