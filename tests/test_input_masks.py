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

    masked = SimpleNamespace(aug="mask", task=PICK, detector="color", tracker="flow",
                             rollout_tracker="flow:rigid")  # fmt: skip
    assert run_masking("auto", masked, "flow:grabcut") == InputMasking("tracked", PICK, "color",
                                                                       "flow:grabcut")  # fmt: skip
    assert run_masking("auto", masked).tracker == "flow:rigid"  # the run's test-time tracker
    assert run_masking("auto", masked, "train").tracker == "flow"  # its training tracker
    with pytest.raises(ConfigError, match="input masks 'gt'; valid with --input-masks tracked"):
        run_masking("gt", masked, "flow:rigid")
    with pytest.raises(ConfigError, match="tracker 'flow:fast'"):
        run_masking("tracked", masked, "flow:fast")
    res = EvalResult(PICK, "am+mask", [VariantResult("id")], input_masks="tracked",
                     input_tracker="flow:rigid")  # fmt: skip
    assert EvalResult.from_dict(res.to_dict()).input_tracker == "flow:rigid"
    assert "input_tracker" not in EvalResult(PICK, "am", [VariantResult("id")]).to_dict()


def test_the_test_time_tracker_is_rigid_for_flow_runs_and_the_training_one_otherwise():
    from mmil.config.sections import rollout_tracker
    from mmil.evaluation.input_masks import check_tracker_choice, recorded_tracker

    assert rollout_tracker("flow") == rollout_tracker("flow", "auto") == "flow:rigid"
    assert rollout_tracker("flow", "train") == "flow"
    # Another training tracker is kept: auto adds rigid parts to the default one only.
    assert rollout_tracker("flow:grabcut") == "flow:grabcut"
    assert rollout_tracker("sam2:tiny.pt", "auto") == "sam2:tiny.pt"
    assert rollout_tracker("flow", "flow:memory") == "flow:memory"
    with pytest.raises(ConfigError, match=r"'flow:fast' is neither auto, train nor a tracker spec"):
        check_tracker_choice("flow:fast")
    with pytest.raises(ConfigError, match="valid: auto, train, flow"):
        check_tracker_choice("rigid")
    # The record names a tracker only where it is not the training one.
    rigid = InputMasking("tracked", PICK, tracker="flow:rigid")
    assert recorded_tracker(rigid, "flow") == "flow:rigid"
    assert recorded_tracker(rigid, "flow:rigid") == ""
    assert recorded_tracker(InputMasking("gt", PICK, tracker="flow:rigid"), "flow") == ""


def test_a_mask_run_notes_its_test_time_tracker_and_an_older_policy_file_keeps_its_training_one(
    tmp_path,
):
    from mmil.config import layout
    from mmil.config.resolved import RunConfig
    from mmil.config.train_config import TrainConfig
    from mmil.evaluation.loading import load_for_evaluation
    from mmil.policies import DiffusionPolicy, save_policy

    def saved(name, **fields):
        cfg = TrainConfig.preset("smoke", task=PICK, aug="mask", **fields)
        policy = DiffusionPolicy(RunConfig.resolve(cfg, proprio_dim=9).policy)
        path = tmp_path / name / "policy.pt"
        path.parent.mkdir()
        save_policy(path, policy)
        return path, policy

    path, policy = saved("default")
    assert policy.config.extra["rollout_tracker"] == "flow:rigid"
    assert load_for_evaluation(path).rollout_tracker == "flow:rigid"
    # A run directory reads its config.json, which says the same; one of before eval.tracker
    # (format 3) keeps the training tracker.
    config = TrainConfig.preset("smoke", task=PICK, aug="mask").to_dict()
    layout.write_config(path.parent, config)
    assert load_for_evaluation(path.parent).rollout_tracker == "flow:rigid"
    del config["eval"]["tracker"]
    layout.write_config(path.parent, {**config, "format": 3})
    assert load_for_evaluation(path.parent).rollout_tracker == "flow"
    path, policy = saved("train", eval_tracker="train")
    assert load_for_evaluation(path).rollout_tracker == "flow"
    # A policy file written before eval.tracker existed notes no test-time tracker.
    del policy.config.extra["rollout_tracker"]
    save_policy(path, policy)
    loaded = load_for_evaluation(path)
    assert (loaded.tracker, loaded.rollout_tracker) == ("flow", "flow")
