"""Tests of mmil.envs.make_env: specs, keys, seeding, bad inputs, divergence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mmil.envs import TASKS, make_env
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from mmil import keys
from mmil.errors import ActionError, UnknownTaskError, UnknownVariantError

PAIRS = [(task, variant) for task, variants in TASKS.items() for variant in variants]


@pytest.fixture(scope="module")
def pick_env():
    env = make_env("pick_bottle_from_shelf", seed=0)
    yield env
    env.close()


@pytest.mark.parametrize(("task", "variant"), PAIRS)
def test_check_env_specs_passes_for_every_task_and_variant(task, variant):
    env = make_env(task, variant, seed=0, image_size=(24, 32))
    check_env_specs(env)
    env.close()


def test_observation_keys_have_the_documented_shapes_and_dtypes(pick_env):
    td = pick_env.reset()
    for cam in keys.CAMERAS:
        assert td[keys.rgb_key(cam)].shape == (3, 96, 128)
        assert td[keys.rgb_key(cam)].dtype == torch.uint8
        assert td[keys.gt_mask_key(cam)].shape == (1, 96, 128)
        assert td[keys.gt_mask_key(cam)].dtype == torch.bool
        assert td[keys.robot_mask_key(cam)].dtype == torch.bool
    assert td[keys.PROPRIO].shape == (9,)
    assert td[keys.PROPRIO].dtype == torch.float32
    assert pick_env.action_spec.shape == (keys.ACTION_DIM,)


def test_head_camera_sees_the_bottle_at_the_first_step(pick_env):
    for seed in range(3):
        td = pick_env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(seed)}, []))
        assert td[keys.gt_mask_key(keys.HEAD)].sum() > 20


def test_raises_action_error_on_wrong_action_shape(pick_env):
    td = pick_env.reset()
    td[keys.ACTION] = torch.zeros(6)
    with pytest.raises(ActionError):
        pick_env.step(td)


def test_raises_action_error_on_nan_action(pick_env):
    td = pick_env.reset()
    td[keys.ACTION] = torch.tensor([np.nan, 0, 0, 0, 0, 0, 1.0])
    with pytest.raises(ActionError):
        pick_env.step(td)


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(UnknownTaskError, match="place_banana_on_plate"):
        make_env("juggle")


def test_unknown_variant_lists_valid_variants():
    with pytest.raises(UnknownVariantError, match="ood_shelf"):
        make_env("pick_bottle_from_shelf", "ood_floor")
