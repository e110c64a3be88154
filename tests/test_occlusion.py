"""Occluded cameras at test time (``mmil.eval --occlude``): the transform, the worker env, the
evaluation's checks and its records."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import json

import pytest
import torch
from _external_envs import KEY_MAP, MAX_STEPS
from tensordict import TensorDict
from test_eval_external import _policy_file

from mmil.envs import make_env
from mmil.errors import ConfigError, TransformInputError
from mmil.evaluation import EvalConfig, evaluate
from mmil.evaluation.external import ExternalEnv
from mmil.evaluation.input_masks import InputMasking
from mmil.evaluation.results import EvalResult
from mmil.evaluation.rollout import worker_env
from mmil.keys import CAMERAS, gt_mask_key, rgb_key, robot_mask_key
from mmil.transforms import OccludeCameras

PICK = "pick_bottle_from_shelf"
SIZE = (48, 64)


def test_the_named_cameras_become_one_colour_and_the_others_stay_as_they_were():
    images = torch.randint(1, 255, (2, 3, 4, 5), dtype=torch.uint8)
    td = TensorDict({rgb_key("head"): images.clone(), rgb_key("in_hand"): images.clone()}, [2])
    out = OccludeCameras(["head"], fill=(10, 20, 30))(td)
    assert torch.equal(out[rgb_key("in_hand")], images)
    head = out[rgb_key("head")]
    assert head.shape == images.shape and head.dtype == torch.uint8
    assert head[:, 0].unique().tolist() == [10] and head[:, 2].unique().tolist() == [30]


def test_bad_cameras_fills_and_images_are_refused_by_name():
    with pytest.raises(ConfigError, match="at least one camera"):
        OccludeCameras([])
    with pytest.raises(ConfigError, match="repeat"):
        OccludeCameras(["head", "head"])
    with pytest.raises(ConfigError, match="left.rgb"):
        OccludeCameras(["left.rgb"])
    with pytest.raises(ConfigError, match=r"fill=\(0, 0\)"):
        OccludeCameras(["head"], fill=(0, 0))
    floats = TensorDict({rgb_key("head"): torch.zeros(3, 2, 2)}, [])
    with pytest.raises(TransformInputError, match="uint8"):
        OccludeCameras(["head"])(floats)
    with pytest.raises(TransformInputError, match="in_hand"):
        OccludeCameras(["in_hand"])(floats)  # missing key: the message lists the present ones


@pytest.mark.parametrize("masked", [False, True])
def test_the_worker_env_gives_the_policy_a_black_camera_at_reset_and_step(masked):
    masking = InputMasking("gt", PICK) if masked else None
    kwargs = dict(task=PICK, variant="id", image_size=SIZE, seed=0, masks=True)
    plain = worker_env(make_env, kwargs, [3], "t", None, CAMERAS, masking)
    occluded = worker_env(make_env, kwargs, [3], "t", None, CAMERAS, masking, ("in_hand",))
    try:
        a, b = plain.reset(), occluded.reset()
        assert int(b[rgb_key("in_hand")].max()) == 0
        assert torch.equal(a[rgb_key("head")], b[rgb_key("head")])  # the same trial, untouched
        # The simulator's masks stay the scene's: only what the policy reads is occluded.
        assert torch.equal(a[gt_mask_key("in_hand")], b[gt_mask_key("in_hand")])
        assert b[robot_mask_key("in_hand")].any()
        step = occluded.rand_step(b)["next"]
        assert int(step[rgb_key("in_hand")].max()) == 0 and step[rgb_key("head")].any()
    finally:
        plain.close()
        occluded.close()


def test_an_evaluation_records_its_occluded_cameras_and_refuses_one_the_policy_lacks(tmp_path):
    policy = _policy_file(tmp_path / "p.pt")
    env_fn = ExternalEnv("_external_envs:make_reach", KEY_MAP)
    common = dict(episodes=2, progress=False, env_fn=env_fn,
                  env_kwargs={"max_steps": MAX_STEPS + 2})  # fmt: skip
    result = evaluate(policy, ["default"], out=tmp_path / "o", occlude="in_hand", **common)
    assert result.occluded == ["in_hand"]
    data = json.loads((tmp_path / "o" / "results.json").read_text())
    assert data["occluded"] == ["in_hand"]
    assert EvalResult.from_dict(data).occluded == ["in_hand"]
    assert "Occluded cameras: in_hand" in (tmp_path / "o" / "results.md").read_text()
    plain = evaluate(policy, ["default"], out=tmp_path / "p", **common)
    assert "occluded" not in json.loads((tmp_path / "p" / "results.json").read_text())
    assert EvalResult.from_dict(plain.to_dict()).occluded == []
    with pytest.raises(ConfigError, match="'wrist' to occlude .* Valid choices: head, in_hand"):
        evaluate(policy, ["default"], out=tmp_path / "w", occlude="wrist", **common)
    assert not (tmp_path / "w" / "results.json").exists()


def test_the_flag_spec_is_checked_when_the_config_is_made():
    assert EvalConfig(occlude="head, in_hand").occlude == "head, in_hand"
    with pytest.raises(ConfigError, match="twice"):
        EvalConfig(occlude="head,head")
    with pytest.raises(ConfigError, match="camera to occlude"):
        EvalConfig(occlude="head/rgb")
