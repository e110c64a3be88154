"""Tests of mmil.envs.make_env: specs, keys, seeding, bad inputs, divergence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from mmil import keys
from mmil.envs import TASKS, make_env, privileged_state
from mmil.errors import ActionError, ConfigError, UnknownTaskError, UnknownVariantError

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


@pytest.mark.parametrize("dtype", [torch.float64, torch.int64, torch.bool, torch.float16])
def test_action_of_another_dtype_than_float32_is_refused_naming_it(pick_env, dtype):
    td = pick_env.reset()
    td[keys.ACTION] = torch.zeros(7, dtype=dtype)
    with pytest.raises(
        ActionError, match=f"action of dtype {dtype}: the action spec is float32 \\[7\\]"
    ):
        pick_env.step(td)


def test_joint_target_action_of_the_base_env_must_be_float32_too(pick_env):
    base = pick_env.base_env
    td = base.reset()
    td[keys.ACTION] = base.action_spec.zero().double()
    with pytest.raises(ActionError, match="float32 \\[9\\]"):
        base.step(td)
    td[keys.ACTION] = base.action_spec.zero()
    assert base.step(td)[keys.ACTION].dtype == torch.float32


def test_unknown_task_lists_valid_tasks():
    with pytest.raises(UnknownTaskError, match="place_banana_on_plate"):
        make_env("juggle")


def test_unknown_variant_lists_valid_variants():
    with pytest.raises(UnknownVariantError, match="ood_shelf"):
        make_env("pick_bottle_from_shelf", "ood_floor")


def _start(env, seed=None):
    request = (
        TensorDict({}, [])
        if seed is None
        else TensorDict({keys.EPISODE_SEED: torch.tensor(seed)}, [])
    )
    return env.reset(request)


def test_set_seed_then_reset_reproduces_the_episode():
    first = make_env("place_banana_on_plate", seed=3, image_size=(24, 32))
    second = make_env("place_banana_on_plate", seed=3, image_size=(24, 32))
    for _ in range(2):
        a, b = first.reset(), second.reset()
        assert a[keys.EPISODE_SEED] == b[keys.EPISODE_SEED]
        torch.testing.assert_close(a[keys.rgb_key(keys.HEAD)], b[keys.rgb_key(keys.HEAD)])
    first.set_seed(3)
    again = first.reset()
    second.set_seed(3)
    torch.testing.assert_close(again[keys.PROPRIO], second.reset()[keys.PROPRIO])


def test_episode_seed_in_reset_tensordict_selects_the_episode(pick_env):
    a = _start(pick_env, 11)
    _start(pick_env, 12)
    b = _start(pick_env, 11)
    assert a[keys.EPISODE_SEED] == 11
    torch.testing.assert_close(a[keys.rgb_key(keys.HEAD)], b[keys.rgb_key(keys.HEAD)])
    assert a[keys.INITIAL_DISTANCE] == b[keys.INITIAL_DISTANCE]


def test_different_seeds_give_different_episodes(pick_env):
    a, b = _start(pick_env, 1), _start(pick_env, 2)
    assert not torch.equal(a[keys.rgb_key(keys.HEAD)], b[keys.rgb_key(keys.HEAD)])


def test_place_initial_distance_spans_the_paper_range():
    env = make_env("place_banana_on_plate", seed=0, image_size=(16, 16))
    distances = [float(_start(env, s)[keys.INITIAL_DISTANCE]) for s in range(12)]
    assert min(distances) >= 0.4 and max(distances) <= 1.1
    assert min(distances) < 0.7 <= max(distances)


def test_place_task_starts_with_the_banana_in_hand_and_plate_in_view():
    env = make_env("place_banana_on_plate", seed=0)
    for seed in range(3):
        td = _start(env, seed)
        assert td[keys.gt_mask_key(keys.HEAD)].sum() > 30  # plate (and banana) seen
        assert td[keys.gt_mask_key(keys.IN_HAND)].sum() > 30  # banana between the fingers
    banana = privileged_state(env)["objects"]["banana"][0]
    np.testing.assert_allclose(banana, privileged_state(env)["hand_pos"], atol=0.01)


def test_divergence_ends_the_episode_as_failure_without_raising(pick_env):
    td = pick_env.reset()
    pick_env.base_env.sim.data.qvel[:] = 1e12
    td[keys.ACTION] = torch.zeros(7)
    out = pick_env.step(td)["next"]
    assert out[keys.DIVERGED] and out["terminated"] and out["done"]
    assert not out[keys.SUCCESS]


def test_episode_is_truncated_at_max_steps():
    env = make_env("pick_bottle_from_shelf", seed=0, image_size=(16, 16), max_steps=3)
    rollout = env.rollout(10, break_when_any_done=True)
    assert rollout.shape[0] == 3
    assert rollout["next", "truncated"][-1] and not rollout["next", "terminated"][-1]


def test_reward_is_one_exactly_on_success(pick_env):
    rollout = pick_env.rollout(3)
    assert (rollout["next", "reward"] == rollout["next", keys.SUCCESS].float()).all()


def test_serial_env_batches_two_workers():
    from torchrl.envs import SerialEnv

    env = SerialEnv(2, lambda: make_env("place_banana_on_plate", image_size=(16, 16)))
    env.set_seed(0)
    rollout = env.rollout(2)
    assert rollout[keys.rgb_key(keys.HEAD)].shape == (2, 2, 3, 16, 16)
    env.close()


def test_gymnasium_ids_build_the_variant():
    import gymnasium

    env = gymnasium.make("mmil/PickBottleFromShelf-v0", variant="ood_shelf", image_size=(16, 16))
    obs, info = env.reset(seed=0, options={"episode_seed": 5})
    assert info["seed"] == 5 and obs["head"]["rgb"].shape == (3, 16, 16)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs["proprio"].shape == (9,) and reward in (0.0, 1.0)
    env.close()


def _parallel_worker():
    return make_env("pick_bottle_from_shelf", image_size=(16, 16))


@pytest.mark.slow
def test_parallel_env_with_spawn_renders_in_workers():
    from torchrl.envs import ParallelEnv

    env = ParallelEnv(2, _parallel_worker, mp_start_method="spawn", metadata_from_workers=True)
    env.set_seed(0)
    rollout = env.rollout(2)
    assert rollout[keys.rgb_key(keys.IN_HAND)].shape == (2, 2, 3, 16, 16)
    env.close()


def test_masks_off_drops_the_mask_keys_and_keeps_specs_valid():
    env = make_env("pick_bottle_from_shelf", seed=0, image_size=(16, 16), masks=False)
    check_env_specs(env)
    td = env.reset()
    assert keys.gt_mask_key(keys.HEAD) not in td.keys(True)
    assert td[keys.rgb_key(keys.IN_HAND)].shape == (3, 16, 16)


def test_robot_mask_covers_exactly_the_pixels_that_change_when_the_robot_is_hidden(pick_env):
    import mujoco

    td = _start(pick_env, 0)
    base = pick_env.base_env
    renderer = mujoco.Renderer(base.sim.model, 96, 128)
    option = mujoco.MjvOption()
    option.geomgroup[2] = 0
    renderer.enable_segmentation_rendering()
    renderer.update_scene(base.sim.data, keys.HEAD, scene_option=option)
    seg_without_robot = renderer.render()
    renderer.update_scene(base.sim.data, keys.HEAD)
    seg_with_robot = renderer.render()
    renderer.close()
    changed = torch.from_numpy((seg_with_robot != seg_without_robot).any(-1))
    robot = td[keys.robot_mask_key(keys.HEAD)][0]
    assert robot.any()
    assert torch.equal(robot, changed)


def test_render_every_renders_only_the_frames_a_chunked_actor_reads():
    from mmil.envs.env import renders_step

    env = make_env("place_banana_on_plate", "id", image_size=(24, 32), seed=0, masks=False,
                   render_every=(4, 2))  # fmt: skip
    td = env.reset()
    lit = [bool(td["observation", "head", "rgb"].any())]
    action = torch.zeros(7)
    for _ in range(9):
        td = env.step(td.set("action", action))["next"]
        lit.append(bool(td["observation", "head", "rgb"].any()))
    assert lit == [renders_step((4, 2), s) for s in range(10)]
    assert lit == [True, False, False, True, True, False, False, True, True, False]
    assert np.isfinite(td["observation", "proprio"].numpy()).all()  # proprio at every step


@pytest.mark.parametrize("bad", [(0, 2), (8,), (8, 2.5), "8,2"])
def test_a_bad_render_every_names_the_expected_pair(bad):
    with pytest.raises(ConfigError, match="need \\(Ta, To\\)"):
        make_env("place_banana_on_plate", "id", image_size=(24, 32), render_every=bad)
