"""Tests of mmil.envs.ik (whole-body IK) and mmil.envs.ik_action (the 7-D action transform)."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest
import torch

from mmil import keys
from mmil.envs import make_env, privileged_state
from mmil.envs.ik import DisplacementCollisionLimit, WholeBodyIK
from mmil.envs.robot import IK_JOINTS
from mmil.envs.variants import get_variant

PICK_START = np.array([0, 0, 0, 0.0, -0.3, 0, -1.27, 0])


@pytest.fixture(scope="module")
def variant():
    return get_variant("pick_bottle_from_shelf", "id")


def _push_down(ik: WholeBodyIK, steps: int = 120) -> float:
    """Drive the hand down and back into the base; the closest arm-base distance reached."""
    ik.reset(PICK_START)
    closest = np.inf
    for _ in range(steps):
        ik.move_target(np.array([-0.01, 0, -0.03]), np.zeros(3))
        ik.solve()
        closest = min(closest, ik.distance("upper_arm", "base_body"))
    return closest


def test_ik_model_has_no_object_degrees_of_freedom(variant):
    ik = WholeBodyIK(variant)
    free = mujoco.mjtJoint.mjJNT_FREE
    assert not (ik.model.jnt_type == free).any()
    assert ik.model.nv == len(IK_JOINTS) + 5  # torso, head pan/tilt, two fingers


def test_ik_reaches_a_small_relative_motion_within_a_millimetre(variant):
    ik = WholeBodyIK(variant)
    ik.reset(PICK_START)
    start = ik.hand_pose().translation()
    for _ in range(5):
        ik.move_target(np.array([0.01, 0.005, 0.01]), np.array([0.0, 0.0, 0.02]))
        ik.solve()
    reached = ik.hand_pose()
    error = np.linalg.norm(reached.translation() - ik.T_world_target.translation())
    assert error < 1e-3
    assert np.linalg.norm(reached.translation() - start - [0.05, 0.025, 0.05]) < 2e-3


def test_collision_fix_keeps_arm_one_centimetre_from_base(variant):
    assert _push_down(WholeBodyIK(variant)) > 0.0095


def test_collision_pairs_are_in_mujocos_geom_type_order(variant):
    # MuJoCo 3.3.0 (the metaworld extra's) returns a reversed pair's closest points unswapped.
    limit = WholeBodyIK(variant).limits[-1]
    types = limit.model.geom_type
    assert isinstance(limit, DisplacementCollisionLimit) and limit.geom_id_pairs
    assert all(types[a] <= types[b] for a, b in limit.geom_id_pairs)


def test_stock_collision_limit_lets_the_arm_sink_below_the_minimum(variant, monkeypatch):
    # Documents why DisplacementCollisionLimit exists: mink's velocity bound is 1/dt too loose.
    monkeypatch.setattr(
        DisplacementCollisionLimit,
        "compute_qp_inequalities",
        mink.CollisionAvoidanceLimit.compute_qp_inequalities,
    )
    assert _push_down(WholeBodyIK(variant)) < 0.009


def test_anti_windup_keeps_target_near_reached_pose_at_a_joint_limit(variant):
    ik = WholeBodyIK(variant, max_lead=(0.05, 0.3))
    ik.reset(PICK_START)
    clipped = []
    for _ in range(60):
        ik.move_target(np.array([0.0, 0.0, 0.05]), np.zeros(3))  # far above arm_lift's reach
        clipped.append(ik.solve()[1])
    lead = np.linalg.norm(ik.T_world_target.translation() - ik.hand_pose().translation())
    assert lead <= 0.05 + 1e-6
    assert clipped[-1]
    q_before = ik.robot_qpos()
    for _ in range(20):
        ik.move_target(np.array([0.0, 0.0, 0.05]), np.zeros(3))
        ik.solve()
    # Pushing on against the limit must not make the joints wander.
    assert np.abs(ik.robot_qpos() - q_before).max() < 0.05


def test_without_anti_windup_the_target_runs_away(variant):
    ik = WholeBodyIK(variant, max_lead=(1e9, 1e9))
    ik.reset(PICK_START)
    for _ in range(60):
        ik.move_target(np.array([0.0, 0.0, 0.05]), np.zeros(3))
        ik.solve()
    assert np.linalg.norm(ik.T_world_target.translation() - ik.hand_pose().translation()) > 0.5


def test_ik_respects_joint_limits_under_extreme_commands(variant):
    ik = WholeBodyIK(variant)
    ik.reset(PICK_START)
    m = ik.model
    rng = np.random.default_rng(0)
    for _ in range(80):
        ik.move_target(rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.25, 0.25, 3))
        ik.solve()
        q = ik.robot_qpos()
        for joint, value in zip(IK_JOINTS, q):
            low, high = m.jnt_range[m.joint(joint).id]
            assert low - 1e-6 <= value <= high + 1e-6, joint


def test_physical_hand_tracks_the_commanded_pose_within_millimetres():
    env = make_env("pick_bottle_from_shelf", seed=0, image_size=(16, 16))
    td = env.reset()
    moving, settled = [], []
    for step in range(26):
        still = step >= 20
        action = np.r_[np.zeros(6) if still else [0.01, 0.005, 0.005, 0, 0, 0.03], 1.0]
        td[keys.ACTION] = torch.tensor(action, dtype=torch.float32)
        td = env.step(td)["next"]
        state = privileged_state(env)
        error = np.linalg.norm(state["hand_pos"] - state["command_hand_pos"])
        (settled if still else moving).append(error)
    # A steady 1.2 cm/step sweep lags a few mm behind the command; at rest it converges.
    assert np.mean(moving) < 0.006
    assert settled[-1] < 0.002


def test_out_of_range_action_is_clipped_and_reported():
    env = make_env("pick_bottle_from_shelf", seed=0, image_size=(16, 16))
    td = env.reset()
    assert not td[keys.IK_CLIPPED]
    td[keys.ACTION] = torch.tensor([1.0, 0, 0, 0, 0, 0, 5.0])
    out = env.step(td)["next"]
    assert out[keys.IK_CLIPPED]
    state = privileged_state(env)
    # The command moved by at most the action bound (5 cm), not by 1 m.
    assert np.linalg.norm(state["command_hand_pos"] - state["hand_pos"]) < 0.06


def test_delta_to_steers_the_commanded_hand_onto_a_world_pose():
    from mmil.envs import delta_to

    env = make_env("pick_bottle_from_shelf", seed=0, image_size=(16, 16))
    td = env.reset()
    start = privileged_state(env)
    goal = start["command_hand_pos"] + np.array([0.12, -0.06, 0.05])
    rotation = start["command_hand_rot"]
    for _ in range(15):
        motion = delta_to(env, goal, rotation, max_translation=0.02)
        assert np.linalg.norm(motion[:3]) <= 0.02 + 1e-9
        td[keys.ACTION] = torch.tensor(np.r_[motion, 1.0], dtype=torch.float32)
        td = env.step(td)["next"]
    state = privileged_state(env)
    assert np.linalg.norm(state["command_hand_pos"] - goal) < 1e-3
    assert np.linalg.norm(state["hand_pos"] - goal) < 5e-3
    np.testing.assert_allclose(state["command_hand_rot"], rotation, atol=1e-3)


def test_privileged_state_reports_objects_base_and_hand():
    env = make_env("place_banana_on_plate", seed=0, image_size=(16, 16))
    env.reset()
    state = privileged_state(env)
    assert set(state["objects"]) == {"plate", "banana"}
    assert state["base_pose"].shape == (3,)
    assert state["hand_rot"].shape == (3, 3)
    assert 0.0 <= state["gripper_opening"] < 0.02  # closed on the banana
