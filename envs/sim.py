"""Physics of one scene: joint-target control at 10 Hz over 2 ms MuJoCo steps.

:class:`HsrSim` owns the physics model and data. Each control step it moves the position
actuators' targets linearly from the previous to the new joint targets across the 50 substeps
(a step change kicks the arm; interpolation plus gravity compensation tracked within ~2 mm in
the sketch), drives the torso at half the arm_lift target, holds the head, and reports
divergence instead of raising, so the env can end the episode cleanly.
"""

from __future__ import annotations

import mujoco
import numpy as np

from .robot import (
    BASE_BODY,
    FINGER_JOINTS,
    FINGER_RANGE,
    HAND_SITE,
    HEAD_JOINTS,
    IK_JOINTS,
    ROBOT_GEOM_GROUP,
    TORSO_RATIO,
)
from .scene import PARKING_XY, build_scene
from .variants import Variant

CONTROL_HZ = 10.0
#: Physics state beyond these magnitudes (m, rad, m/s, rad/s) counts as diverged.
_MAX_QPOS, _MAX_QVEL = 100.0, 200.0
_INSTABILITY_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def _quat_from_matrix(matrix: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(matrix, dtype=float).ravel())
    return quat


class HsrSim:
    """Physics model, data and the robot's joint-target interface for one variant.

    Args:
        variant: the environment to build.

    Examples:
        >>> from mmil.envs.variants import get_variant
        >>> sim = HsrSim(get_variant("place_banana_on_plate", "id"))
        >>> sim.step(sim.robot_qpos(), gripper=0.05)
        False
    """

    def __init__(self, variant: Variant) -> None:
        self.variant = variant
        self.model = build_scene(variant).compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.n_substeps = int(round(1.0 / (CONTROL_HZ * m.opt.timestep)))
        self._qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in IK_JOINTS])
        self._vadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in IK_JOINTS])
        self._finger_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in FINGER_JOINTS])
        self._head_qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in HEAD_JOINTS])
        self._torso_qadr = m.jnt_qposadr[m.joint("torso_lift").id]
        self._act_ik = np.array([m.actuator(j).id for j in IK_JOINTS])
        self._act_head = np.array([m.actuator(j).id for j in HEAD_JOINTS])
        self._act_torso = m.actuator("torso_lift").id
        self._act_grip = m.actuator("gripper").id
        self._hand_site = m.site(HAND_SITE).id
        self._base_body = m.body(BASE_BODY).id
        self.robot_geoms = np.flatnonzero(m.geom_group == ROBOT_GEOM_GROUP)
        self._ctrl_prev = self.data.ctrl.copy()

    # ---------------------------------------------------------------- state setting
    def reset(self, robot_qpos: np.ndarray, head: tuple[float, float], gripper: float) -> None:
        """Put the robot at rest at ``robot_qpos`` (the IK joints), all free objects parked."""
        mujoco.mj_resetData(self.model, self.data)
        m, d = self.model, self.data
        for j in range(m.njnt):
            if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                adr = m.jnt_qposadr[j]
                d.qpos[adr : adr + 3] = [PARKING_XY[0] - 0.5 * j, PARKING_XY[1], 0.2]
        d.qpos[self._qadr] = robot_qpos
        d.qpos[self._head_qadr] = head
        d.qpos[self._torso_qadr] = TORSO_RATIO * robot_qpos[3]
        d.qpos[self._finger_qadr] = np.clip(gripper, *FINGER_RANGE)
        d.ctrl[self._act_head] = head
        self._set_targets(robot_qpos, gripper)
        self._ctrl_prev = d.ctrl.copy()
        mujoco.mj_forward(m, d)

    def set_body_pose(self, body: str, pos: np.ndarray, rotation: np.ndarray | None = None) -> None:
        """Place a free body (position, optional 3x3 rotation) and zero its velocity."""
        joint = self.model.body(body).jntadr[0]
        qadr, vadr = self.model.jnt_qposadr[joint], self.model.jnt_dofadr[joint]
        self.data.qpos[qadr : qadr + 3] = pos
        if rotation is not None:
            self.data.qpos[qadr + 3 : qadr + 7] = _quat_from_matrix(rotation)
        self.data.qvel[vadr : vadr + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def _set_targets(self, robot_qpos: np.ndarray, gripper: float) -> None:
        self.data.ctrl[self._act_ik] = robot_qpos
        self.data.ctrl[self._act_torso] = TORSO_RATIO * robot_qpos[3]
        self.data.ctrl[self._act_grip] = gripper

    # ---------------------------------------------------------------------- stepping
    def step(self, robot_target: np.ndarray, gripper: float, n_substeps: int | None = None) -> bool:
        """Advance one control step towards joint targets; returns True if the physics diverged.

        Args:
            robot_target: targets of :data:`~mmil.envs.robot.IK_JOINTS` (m, rad).
            gripper: finger travel target per finger (m), 0 closed.
            n_substeps: physics steps to take (default: one 10 Hz control period).
        """
        d = self.data
        start = self._ctrl_prev.copy()
        self._set_targets(robot_target, gripper)
        goal = d.ctrl.copy()
        n = self.n_substeps if n_substeps is None else n_substeps
        for k in range(n):
            a = (k + 1) / n
            d.ctrl[:] = (1 - a) * start + a * goal
            mujoco.mj_step(self.model, d)
        self._ctrl_prev = goal
        return self.diverged()

    def diverged(self) -> bool:
        """NaN or huge state, or MuJoCo flagged an instability since the last reset."""
        d = self.data
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return True
        if np.abs(d.qpos).max() > _MAX_QPOS or np.abs(d.qvel).max() > _MAX_QVEL:
            return True
        # MuJoCo resets the data itself on a bad qpos/qvel/qacc and only leaves a warning.
        return any(int(d.warning[w].number) > 0 for w in _INSTABILITY_WARNINGS)

    # -------------------------------------------------------------------- reading
    def robot_qpos(self) -> np.ndarray:
        """Current positions of the IK joints (base x, y, yaw, then the arm)."""
        return self.data.qpos[self._qadr].copy()

    def robot_qvel(self) -> np.ndarray:
        return self.data.qvel[self._vadr].copy()

    def finger_opening(self) -> float:
        """Mean finger travel (m): 0 closed, ~0.05 open."""
        return float(self.data.qpos[self._finger_qadr].mean())

    def base_pose(self) -> np.ndarray:
        """Base (x, y, yaw) in the world."""
        return self.robot_qpos()[:3]

    def base_velocity(self) -> np.ndarray:
        """Base (vx, vy, wz) in the base frame."""
        vx, vy, wz = self.data.qvel[self._vadr[:3]]
        yaw = self.data.qpos[self._qadr[2]]
        c, s = np.cos(yaw), np.sin(yaw)
        return np.array([c * vx + s * vy, -s * vx + c * vy, wz])

    def hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Physical hand site pose: world position [3] and rotation [3, 3]."""
        site = self.data.site(self._hand_site)
        return site.xpos.copy(), site.xmat.reshape(3, 3).copy()

    def body_pose(self, body: str) -> tuple[np.ndarray, np.ndarray]:
        """World position [3] and rotation [3, 3] of a body."""
        b = self.data.body(body)
        return b.xpos.copy(), b.xmat.reshape(3, 3).copy()

    def in_contact(self, geoms_a: np.ndarray, geoms_b: np.ndarray) -> bool:
        """Whether any geom of ``geoms_a`` touches any geom of ``geoms_b``."""
        d = self.data
        g1, g2 = d.contact.geom1[: d.ncon], d.contact.geom2[: d.ncon]
        hit = (np.isin(g1, geoms_a) & np.isin(g2, geoms_b)) | (
            np.isin(g2, geoms_a) & np.isin(g1, geoms_b)
        )
        return bool(hit.any())
