"""Tests of mmil.envs.robot (the HSR-like robot) and mmil.envs.sim (its physics)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mmil.envs.robot import (
    ARM_JOINTS,
    BODY_GEOMS,
    GRIPPER_OPEN,
    HAND_GEOMS,
    HAND_SITE,
    IK_JOINTS,
    ROBOT_GEOM_GROUP,
    add_robot,
)
from mmil.envs.sim import HsrSim
from mmil.envs.variants import get_variant

HOME = np.array([0, 0, 0, 0.2, -0.3, 0, -1.27, 0])


@pytest.fixture(scope="module")
def robot_model() -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    add_robot(spec)
    return spec.compile()


@pytest.fixture()
def sim() -> HsrSim:
    return HsrSim(get_variant("pick_bottle_from_shelf", "id"))


def _fk(model: mujoco.MjModel, values: dict[str, float]) -> np.ndarray:
    data = mujoco.MjData(model)
    for joint, value in values.items():
        data.qpos[model.jnt_qposadr[model.joint(joint).id]] = value
    mujoco.mj_kinematics(model, data)
    return data.site(HAND_SITE).xpos.copy()


def test_every_robot_geom_is_in_the_robot_group_and_nothing_else_is():
    model = HsrSim(get_variant("place_banana_on_plate", "id")).model
    robot_bodies = set()
    base = model.body("base_link").id
    for b in range(model.nbody):
        root = b
        while root not in (0, base):
            root = model.body_parentid[root]
        if root == base:
            robot_bodies.add(b)
    in_group = model.geom_group == ROBOT_GEOM_GROUP
    on_robot = np.isin(model.geom_bodyid, list(robot_bodies))
    assert (in_group == on_robot).all()


def test_joint_ranges_follow_the_hsrb4s_urdf(robot_model):
    expected = {"arm_lift": (0, 0.69), "arm_flex": (-2.62, 0), "arm_roll": (-2.09, 3.84),
                "wrist_flex": (-1.92, 1.22), "wrist_roll": (-1.92, 3.67)}  # fmt: skip
    for joint, (low, high) in expected.items():
        np.testing.assert_allclose(robot_model.jnt_range[robot_model.joint(joint).id], (low, high))


def test_arm_lift_raises_the_hand_by_the_same_amount(robot_model):
    low = _fk(robot_model, {"arm_lift": 0.0})
    high = _fk(robot_model, {"arm_lift": 0.5})
    np.testing.assert_allclose(high - low, [0, 0, 0.5], atol=1e-9)


def test_straight_arm_puts_the_hand_at_the_urdf_height(robot_model):
    # arm_lift 0.340 + arm 0.345 + palm 0.1405 + grasp point 0.065 above the floor, all joints 0.
    hand = _fk(robot_model, {})
    np.testing.assert_allclose(hand[2], 0.340 + 0.345 + 0.1405 + 0.065, atol=1e-9)
    np.testing.assert_allclose(hand[:2], [0.141 + 0.005 + 0.012, 0.078], atol=1e-9)


def test_negative_arm_flex_tilts_the_arm_forward(robot_model):
    assert _fk(robot_model, {"arm_flex": -1.0})[0] > _fk(robot_model, {})[0] + 0.2


def test_cameras_exist_on_head_and_palm(robot_model):
    assert robot_model.body(robot_model.camera("head").bodyid[0]).name == "head_tilt_link"
    assert robot_model.body(robot_model.camera("in_hand").bodyid[0]).name == "hand_palm_link"


def test_torso_follows_half_the_arm_lift(sim):
    sim.reset(HOME, (0.0, 0.0), GRIPPER_OPEN)
    target = HOME.copy()
    target[3] = 0.5
    for _ in range(30):
        sim.step(target, GRIPPER_OPEN)
    torso = sim.data.qpos[sim.model.jnt_qposadr[sim.model.joint("torso_lift").id]]
    np.testing.assert_allclose(torso, 0.25, atol=0.005)


def test_joint_targets_are_tracked_closely(sim):
    sim.reset(HOME, (0.0, 0.0), GRIPPER_OPEN)
    target = HOME + np.array([0.1, -0.05, 0.2, 0.1, -0.3, 0.2, 0.2, 0.3])
    for _ in range(20):
        sim.step(target, GRIPPER_OPEN)
    np.testing.assert_allclose(sim.robot_qpos(), target, atol=5e-3)


def test_gripper_opens_and_closes(sim):
    sim.reset(HOME, (0.0, 0.0), 0.0)
    for _ in range(10):
        sim.step(HOME, GRIPPER_OPEN)
    assert sim.finger_opening() == pytest.approx(GRIPPER_OPEN, abs=2e-3)
    for _ in range(10):
        sim.step(HOME, 0.0)
    assert sim.finger_opening() < 2e-3


def test_arm_collides_with_the_body_but_not_with_itself(robot_model):
    m = robot_model

    def collides(a: str, b: str) -> bool:
        ga, gb = m.geom(a).id, m.geom(b).id
        return bool(
            m.geom_contype[ga] & m.geom_conaffinity[gb]
            or m.geom_contype[gb] & m.geom_conaffinity[ga]
        )

    assert all(collides(h, b) for h in HAND_GEOMS for b in BODY_GEOMS)
    assert not collides("palm", "upper_arm")
    assert not collides("base_body", "head")


def test_ik_joint_order_is_base_then_arm():
    assert IK_JOINTS[:3] == ("base_x", "base_y", "base_yaw")
    assert IK_JOINTS[3:] == ARM_JOINTS


def test_sim_reports_divergence_instead_of_raising(sim):
    sim.reset(HOME, (0.0, 0.0), GRIPPER_OPEN)
    sim.data.qvel[:] = np.nan
    assert sim.step(HOME, GRIPPER_OPEN) is True
