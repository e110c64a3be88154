"""Tests of the scripted experts (mmil.envs.experts): success, action limits, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmil import keys
from mmil.data.collection import episode_seed, run_expert_episode
from mmil.envs import TASKS, make_env, privileged_state
from mmil.envs.experts import (
    MAX_STEP_ROTATION,
    MAX_STEP_TRANSLATION,
    ExpertPolicy,
    make_expert,
)
from mmil.errors import ConfigError, UnknownTaskError

SMALL = (24, 32)  # the experts read the physics, not the images
PAIRS = [(task, variant) for task, variants in TASKS.items() for variant in variants]


def solved(rollout) -> bool:
    return bool(rollout.get((keys.NEXT, keys.SUCCESS))[-1].any())


@pytest.fixture(scope="module", params=list(TASKS))
def task_env(request):
    env = make_env(request.param, image_size=SMALL)
    yield request.param, env
    env.close()


def test_make_expert_rejects_unknown_task_listing_the_tasks():
    with pytest.raises(UnknownTaskError, match="pick_bottle_from_shelf, place_banana_on_plate"):
        make_expert("pour_tea")


@pytest.fixture(scope="module")
def id_rollout(task_env):
    task, env = task_env
    expert = make_expert(task)
    return task, expert, run_expert_episode(env, expert, seed=episode_seed(0, 0, 0))


def test_expert_solves_an_id_episode(id_rollout):
    _, expert, rollout = id_rollout
    assert solved(rollout)
    assert rollout.get((keys.NEXT, "terminated"))[-1].item()
    assert expert.phase != expert.waypoints[0].name


def test_actions_stay_within_the_expert_step_limits(id_rollout):
    _, _, rollout = id_rollout
    actions = rollout[keys.ACTION]
    assert actions.shape[-1] == keys.ACTION_DIM and actions.dtype == torch.float32
    assert actions[:, :3].norm(dim=-1).max() <= MAX_STEP_TRANSLATION + 1e-6
    # Small rotations: the rpy components are bounded by the axis-angle norm (to first order).
    assert actions[:, 3:6].abs().max() <= MAX_STEP_ROTATION + 1e-3
    assert set(actions[:, 6].tolist()) <= {-1.0, 1.0}


def test_same_seed_gives_the_same_actions(task_env):
    task, env = task_env
    expert = make_expert(task)
    first = run_expert_episode(env, expert, seed=11, max_steps=12)
    second = run_expert_episode(env, expert, seed=11, max_steps=12)
    assert torch.equal(first[keys.ACTION], second[keys.ACTION])


def test_expert_policy_writes_the_action_key(task_env):
    task, env = task_env
    expert = make_expert(task)
    td = env.reset()
    expert.reset(env)
    out = ExpertPolicy(expert, env)(td)
    assert out[keys.ACTION].shape == (keys.ACTION_DIM,)


def test_expert_refuses_an_env_not_made_by_make_env():
    from mmil.envs import HsrEnv, get_variant

    env = HsrEnv(get_variant("pick_bottle_from_shelf", "id"), image_size=SMALL)
    env.reset()
    with pytest.raises(ConfigError, match="make_env"):
        make_expert("pick_bottle_from_shelf").reset(env)
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("task, variant", PAIRS)
def test_expert_solves_three_seeds_of_every_variant(task, variant):
    env = make_env(task, variant, image_size=SMALL)
    expert = make_expert(task)
    results = [solved(run_expert_episode(env, expert, episode_seed(1, i, 0))) for i in range(3)]
    env.close()
    assert all(results), results


@pytest.mark.slow
def test_pick_leaves_the_distractors_in_place():
    env = make_env("pick_bottle_from_shelf", "ood_distractor", image_size=SMALL)
    expert = make_expert("pick_bottle_from_shelf")
    for i in range(3):
        assert solved(run_expert_episode(env, expert, episode_seed(2, i, 0)))
        state = privileged_state(env)
        start = state["episode"].objects
        for name, (pos, _) in state["objects"].items():
            if name.startswith("distractor"):
                assert np.linalg.norm(pos[:2] - start[name][0][:2]) < 0.01, name
    env.close()
