"""Meta-World v3 tasks as mmil envs (``mmil.envs.metaworld``), their visual factors and experts.

Skipped without the ``metaworld`` extra (``pip install -e ".[metaworld]"``; CI installs it after
the main suite and runs this file).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from mmil import keys
from mmil.errors import ActionError, UnknownTaskError, UnknownVariantError

pytest.importorskip("metaworld", reason="needs the metaworld extra: pip install -e '.[metaworld]'")

from mmil.envs import metaworld as mw  # noqa: E402

SIZE = (24, 32)
SEED = 3


def _reset(env, seed=SEED):
    return env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(seed)}, []))


@pytest.fixture(scope="module")
def id_frames():
    """Per task: (object poses, raw observation, first frames) of the id variant at SEED."""
    out = {}
    for task in mw.TASKS:
        env = mw.make_env(task, "id", image_size=SIZE)
        td = _reset(env)
        out[task] = (env.object_poses(), env.raw_observation.copy(), td)
        env.close()
    return out


def test_reset_has_the_documented_keys_shapes_and_dtypes():
    env = mw.make_env("pick-place-v3", image_size=SIZE)
    td = _reset(env)
    for cam in mw.CAMERAS:
        assert td[keys.rgb_key(cam)].shape == (3, *SIZE)
        assert td[keys.rgb_key(cam)].dtype == torch.uint8
        for mask in ("gt_mask", "robot_mask"):
            assert td[keys.OBSERVATION, cam, mask].shape == (1, *SIZE)
            assert td[keys.OBSERVATION, cam, mask].dtype == torch.bool
    assert td[keys.PROPRIO].dtype == torch.float32
    assert td[keys.PROPRIO].shape == (len(mw.PROPRIO_NAMES),)
    assert env.action_spec.shape == (mw.ACTION_DIM,)
    assert int(td[keys.EPISODE_SEED]) == SEED
    step = env.step(td.set(keys.ACTION, torch.zeros(mw.ACTION_DIM)))
    assert step[keys.NEXT, keys.SUCCESS].dtype == torch.bool
    assert env.observation_spec.is_in(step[keys.NEXT].exclude("reward", "done", "terminated",
                                                              "truncated"))  # fmt: skip
    env.close()


def test_masks_false_drops_the_mask_keys():
    env = mw.make_env("button-press-v3", image_size=SIZE, masks=False)
    td = _reset(env)
    assert (keys.OBSERVATION, "scene", "gt_mask") not in td.keys(True)
    assert (keys.OBSERVATION, "scene", "rgb") in td.keys(True)
    env.close()


def test_the_same_seed_starts_the_same_episode_and_another_seed_another():
    env = mw.make_env("pick-place-v3", image_size=SIZE, masks=False)
    first = _reset(env, 11)
    poses = env.object_poses()["obj"].copy()
    _reset(env, 12)
    other = env.object_poses()["obj"].copy()
    again = _reset(env, 11)
    assert np.array_equal(env.object_poses()["obj"], poses)
    assert torch.equal(first[keys.rgb_key("scene")], again[keys.rgb_key("scene")])
    assert not np.allclose(poses[:3], other[:3])
    env.close()


def test_id_variant_starts_where_metaworlds_own_env_starts():
    import pickle

    import metaworld
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = mw.make_env("drawer-open-v3", image_size=SIZE, masks=False)
    _reset(env, 5)
    cls = ALL_V3_ENVIRONMENTS["drawer-open-v3"]
    stock = cls()
    data = {"env_cls": cls, "rand_vec": np.zeros(0), "partially_observable": False}
    stock.set_task(metaworld.Task(env_name="drawer-open-v3", data=pickle.dumps(data)))
    stock._freeze_rand_vec, stock.seeded_rand_vec = False, True
    stock.seed(5)
    obs, _ = stock.reset()
    np.testing.assert_allclose(env.raw_observation, obs)
    stock.close()
    env.close()


@pytest.mark.parametrize("task", mw.TASKS)
def test_gt_mask_shows_the_task_objects_and_robot_mask_the_arm(task, id_frames):
    td = id_frames[task][2]
    gt = td[keys.OBSERVATION, "scene", "gt_mask"]
    robot = td[keys.OBSERVATION, "scene", "robot_mask"]
    assert gt.any() and robot.any()
    assert not (gt & robot).any()


@pytest.mark.parametrize("variant", [v for v in mw.VARIANTS if v != mw.ID_VARIANT])
def test_a_factor_changes_the_image_but_not_the_episode(variant, id_frames):
    """Same seed: the task objects start where they do in id; the scene image differs."""
    factor = mw.FactorVariant.parse(variant).factor
    for task in mw.TASKS:
        poses, raw, td_id = id_frames[task]
        env = mw.make_env(task, variant, image_size=SIZE)
        td = _reset(env)
        for body, pose in env.object_poses().items():
            np.testing.assert_allclose(pose, poses[body], atol=1e-9)
        np.testing.assert_allclose(env.raw_observation, raw, atol=1e-9)
        scene = keys.rgb_key("scene")
        assert not torch.equal(td[scene], td_id[scene]), f"{task}/{variant}: same scene image"
        if factor in ("floor_texture", "table_texture", "light", "object_texture"):
            # Appearance only: where everything is in the image stays as it was.
            for cam in mw.CAMERAS:
                for mask in ("gt_mask", "robot_mask"):
                    key = (keys.OBSERVATION, cam, mask)
                    assert torch.equal(td[key], td_id[key]), f"{task}/{variant}: {key} changed"
        if factor == "camera_pose":
            gripper = keys.rgb_key("gripper")
            assert torch.equal(td[gripper], td_id[gripper])
        env.close()


def test_distractors_leave_the_expert_trajectory_unchanged():
    """The distractors collide with nothing, so the same actions give the same states."""
    runs = []
    for variant in ("id", "distractors_2"):
        env = mw.make_env("pick-place-v3", variant, image_size=SIZE, masks=False)
        expert = env.scripted_expert()
        _reset(env)
        states = []
        for _ in range(30):
            env.step(TensorDict({keys.ACTION: expert.act(env)}, []))
            states.append(env.raw_observation.copy())
        runs.append(np.array(states))
        env.close()
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-9)


@pytest.mark.parametrize("strength", mw.STRENGTHS)
def test_distractors_are_on_the_table_and_take_part_in_no_contact(strength):
    env = mw.make_env("button-press-v3", f"distractors_{strength}", image_size=SIZE, masks=False)
    model = env.model
    ids = [g for g in range(model.ngeom) if model.geom(g).name.startswith("mmil_distractor")]
    assert len(ids) == {1: 2, 2: 5}[strength]
    assert not model.geom_contype[ids].any() and not model.geom_conaffinity[ids].any()
    _reset(env)
    bottoms = env.data.geom_xpos[ids, 2] - model.geom_rbound[ids]
    assert (bottoms > -0.05).all()  # above the table top (z = 0), not under it
    env.close()


def test_unknown_names_raise_listing_the_valid_ones():
    with pytest.raises(UnknownVariantError, match="table_texture_1"):
        mw.FactorVariant.parse("table_texture_3")
    with pytest.raises(UnknownTaskError, match="pick-place-v3"):
        mw.MetaWorldEnv("reach-v3")
    assert mw.FactorVariant.parse("default") == mw.FactorVariant("id")


def test_actions_of_another_dtype_or_shape_are_refused():
    env = mw.make_env("button-press-v3", image_size=SIZE, masks=False)
    td = _reset(env)
    with pytest.raises(ActionError, match="float32"):
        env.step(td.clone().set(keys.ACTION, torch.zeros(4, dtype=torch.float64)))
    with pytest.raises(ActionError, match="4 finite values"):
        env.step(td.clone().set(keys.ACTION, torch.full((4,), float("nan"))))
    env.close()


def test_the_task_factories_fit_mmil_eval_env():
    from mmil.evaluation.external import ExternalEnv, check_external_env

    factory = ExternalEnv("mmil.envs.metaworld:button_press")
    assert factory.variant_names(["id", "light_1"]) == ["id", "light_1"]
    env = factory(variant="light_1", image_size=SIZE, seed=0)
    check_external_env(env, "button_press", ("gripper", "scene"), proprio_dim=4, action_dim=4)
    td = env.reset(TensorDict({keys.EPISODE_SEED: torch.tensor(7)}, []))
    assert int(td[keys.EPISODE_SEED]) == 7
    assert env.base_env.episode_seed == 7
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task", mw.TASKS)
def test_the_scripted_expert_succeeds_within_the_step_limit(task):
    from mmil.data.collection import run_expert_episode

    env = mw.make_env(task, image_size=SIZE, masks=False)
    rollout = run_expert_episode(env, env.scripted_expert(), SEED)
    assert bool(rollout[keys.NEXT, keys.SUCCESS][-1])
    assert rollout.batch_size[0] < env.max_steps
    env.close()


def test_rendering_only_the_read_frames_keeps_the_rollout_and_blacks_out_the_rest():
    from mmil.evaluation.rollout import RolloutConfig, run_variant
    from mmil.policies import ChunkedActor, DiffusionPolicy, PolicyConfig

    torch.manual_seed(0)
    cfg = PolicyConfig.preset(
        "smoke", views=("scene", "gripper"), proprio_dim=4, action_dim=4, image_shape=(24, 32)
    )
    policy = DiffusionPolicy(cfg).eval()

    class Logged(torch.nn.Module):
        def __init__(self, actor):
            super().__init__()
            self.actor, self.seen = actor, []
            self.in_keys, self.out_keys = actor.in_keys, actor.out_keys

        def forward(self, td):
            td = self.actor(td)
            self.seen.append(td.get("action").clone())
            return td

    actions = []
    for render_every in (None, (cfg.n_action_steps, cfg.n_obs_steps)):
        logged = Logged(ChunkedActor(policy, seed=0))
        kwargs = {"task": "pick-place-v3", "variant": "id", "image_size": (24, 32),
                  "max_steps": 9, "masks": False, "render_every": render_every}  # fmt: skip
        run_variant("id", mw.make_env, kwargs, logged, RolloutConfig(episodes=1, num_envs=1))
        actions.append(torch.stack(logged.seen))
    assert torch.equal(actions[0], actions[1])
    env = mw.make_env("pick-place-v3", image_size=(24, 32), seed=0, masks=False,
                      render_every=(4, 2))  # fmt: skip
    td = env.reset()
    lit = [bool(td["observation", "scene", "rgb"].any())]
    for _ in range(4):
        td = env.step(td.set("action", torch.zeros(4)))["next"]
        lit.append(bool(td["observation", "scene", "rgb"].any()))
    env.close()
    assert lit == [True, False, False, True, True]
