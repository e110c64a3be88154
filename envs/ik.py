"""Whole-body inverse kinematics (base + arm) with mink, for relative end-effector commands.

:class:`WholeBodyIK` keeps a commanded hand pose (``T_world_target``), moves it by each relative
action, and solves a small QP per sub-iteration (daqp backend) on a separate IK model that holds
the robot and the static world only: free objects would add DoFs the QP is free to move.

Tasks: a :class:`mink.FrameTask` on the hand site, a weak :class:`mink.PostureTask` on the arm
(so the redundant base + arm chain stays near a natural posture), and a :class:`mink.DampingTask`
on the base (yaw most expensive) so small motions use the arm. Limits: joint ranges, joint speeds
and a collision limit keeping the hand and arm 1 cm away from the floor, the shelf and the
robot's body.

Two pitfalls are handled here (both measured in the sketch):

* mink's collision limit bounds the *velocity* ``gain * (d - d_min) / dt``, but the QP variable
  is a displacement; with ``dt < 1`` the bound is ``1/dt`` too loose and the arm sank 38 mm into
  the base. :class:`DisplacementCollisionLimit` evaluates it with ``dt = 1``; a small negative
  bound relaxation (0.2 mm per iteration) cancels the linearisation's creep while the command
  keeps pushing (without it the arm still sank ~0.2 mm per step).
* The IK integrates open loop; if a command is infeasible (a joint limit, an obstacle) the target
  runs away and the arm wanders 10+ rad. Anti-windup pulls the target back to within
  ``max_lead`` of the pose the IK actually reached after every solve.
"""

from __future__ import annotations

import time

import mink
import mujoco
import numpy as np

from .robot import ARM_GEOMS, BODY_GEOMS, HAND_GEOMS, HAND_SITE, IK_JOINTS, VELOCITY_LIMITS
from .scene import build_scene
from .variants import Variant


class DisplacementCollisionLimit(mink.CollisionAvoidanceLimit):
    """mink's collision limit with its bound applied to the QP's displacement, not velocity.

    The QP solves for a displacement ``dq = v * dt`` with ``G dq <= h``; mink's ``h`` is
    ``gain * (d - d_min) / dt``, which lets the hand close ``1/dt`` times the gap per step.
    Evaluating it at ``dt = 1`` gives the intended ``G dq <= gain * (d - d_min)``.

    Each geom pair is also put in MuJoCo's own order (lower geom type first) before
    ``mj_geomDistance`` sees it: MuJoCo 3.3.0 (the version the ``metaworld`` extra pins) returns
    the closest points of a reversed pair unswapped, so mink's contact normal pointed the wrong way
    and the arm sank 4.3 cm into the base (newer MuJoCo swaps them back; the order changes nothing
    there, since the normal and the Jacobian difference both flip).
    """

    def _construct_geom_id_pairs(self, geom_pairs):
        types = self.model.geom_type
        return [
            (a, b) if types[a] <= types[b] else (b, a)
            for a, b in super()._construct_geom_id_pairs(geom_pairs)
        ]

    def compute_qp_inequalities(self, configuration: mink.Configuration, dt: float):
        return super().compute_qp_inequalities(configuration, 1.0)


def yaw_rotation(yaw: float) -> np.ndarray:
    """Rotation matrix [3, 3] about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class WholeBodyIK:
    """Relative hand motion in the base frame -> joint targets of the base and the arm.

    Args:
        variant: the scene (its static world enters the collision limit).
        control_dt: seconds per control step.
        n_iterations: QP solve + integrate iterations per control step (3: ~0.4 mm residual).
        max_lead: anti-windup bound (m, rad) of the target ahead of the reached pose.
        collision: add the collision limit.
        posture_cost: weight pulling the arm joints to the reset posture.
        base_damping: damping cost of base x, y, yaw motion.

    Examples:
        >>> from mmil.envs.variants import get_variant
        >>> ik = WholeBodyIK(get_variant("pick_bottle_from_shelf", "id"))
        >>> q0 = np.array([0, 0, 0, 0.1, -0.3, 0, -1.27, 0])
        >>> ik.reset(q0)
        >>> ik.move_target(np.array([0.02, 0, 0]), np.zeros(3))
        >>> q, clipped = ik.solve()
        >>> q.shape, clipped
        ((8,), False)
    """

    def __init__(
        self,
        variant: Variant,
        *,
        control_dt: float = 0.1,
        n_iterations: int = 3,
        max_lead: tuple[float, float] = (0.05, 0.3),
        collision: bool = True,
        posture_cost: float = 1e-2,
        base_damping: tuple[float, float, float] = (1.0, 1.0, 5.0),
    ) -> None:
        self.model = build_scene(variant, with_objects=False).compile()
        m = self.model
        self.configuration = mink.Configuration(m)
        self.control_dt, self.n_iterations, self.max_lead = control_dt, n_iterations, max_lead
        self._qadr = np.array([m.jnt_qposadr[m.joint(j).id] for j in IK_JOINTS])
        vadr = np.array([m.jnt_dofadr[m.joint(j).id] for j in IK_JOINTS])
        self.hand_task = mink.FrameTask(
            HAND_SITE, "site", position_cost=1.0, orientation_cost=0.5, lm_damping=1e-2
        )
        # Joints outside the IK (head, torso, fingers) are held by a stiff posture cost; the base
        # gets none (it may go anywhere), the arm a weak pull to its reset posture.
        cost = np.ones(m.nv)
        cost[vadr[3:]] = posture_cost
        cost[vadr[:3]] = 0.0
        self.posture_task = mink.PostureTask(m, cost=cost)
        damping = np.zeros(m.nv)
        damping[vadr[:3]] = base_damping
        self.tasks = [self.hand_task, self.posture_task, mink.DampingTask(m, damping)]
        self.limits: list[mink.Limit] = [
            mink.ConfigurationLimit(m),
            mink.VelocityLimit(m, VELOCITY_LIMITS),
        ]
        if collision:
            world = [m.geom(i).name for i in range(m.ngeom) if m.geom_group[i] != 2]
            moving = list(HAND_GEOMS + ARM_GEOMS)
            self.limits.append(
                DisplacementCollisionLimit(
                    m,
                    geom_pairs=[(moving, world), (moving, list(BODY_GEOMS))],
                    minimum_distance_from_collisions=0.01,
                    # Must exceed the motion of one iteration, or a contact is noticed too late.
                    collision_detection_distance=0.06,
                    bound_relaxation=-2e-4,
                )
            )
        self.T_world_target = self.hand_pose()
        self.last_solve_ms = 0.0
        self.qp_failures = 0

    def reset(self, robot_qpos: np.ndarray, head: tuple[float, float] = (0.0, 0.0)) -> None:
        """Start from the robot's joint positions; the target becomes the current hand pose."""
        q = self.model.qpos0.copy()
        q[self._qadr] = robot_qpos
        m = self.model
        for j, value in zip(("head_pan", "head_tilt", "torso_lift"), (*head, 0.5 * robot_qpos[3])):
            q[m.jnt_qposadr[m.joint(j).id]] = value
        self.configuration.update(q)
        self.posture_task.set_target(q)
        self.T_world_target = self.hand_pose()
        self.qp_failures = 0

    def robot_qpos(self) -> np.ndarray:
        """The IK's joint solution for :data:`~mmil.envs.robot.IK_JOINTS`."""
        return self.configuration.q[self._qadr].copy()

    def hand_pose(self) -> mink.SE3:
        """Hand pose the IK solution reaches (world frame)."""
        return self.configuration.get_transform_frame_to_world(HAND_SITE, "site")

    def base_yaw(self) -> float:
        return float(self.configuration.q[self._qadr[2]])

    def move_target(self, dpos_base: np.ndarray, drpy_base: np.ndarray) -> None:
        """Move the commanded hand pose by a base-frame translation and roll-pitch-yaw rotation.

        The rotation (``Rz(yaw) Ry(pitch) Rx(roll)`` about the base axes) turns the hand about its
        own position, so a pure rotation command does not move the grasp point.
        """
        R_world_base = yaw_rotation(self.base_yaw())
        p = self.T_world_target.translation() + R_world_base @ dpos_base
        R = self.T_world_target.rotation().as_matrix()
        R_delta = R_world_base @ mink.SO3.from_rpy_radians(*drpy_base).as_matrix() @ R_world_base.T
        self.T_world_target = mink.SE3.from_rotation_and_translation(
            mink.SO3.from_matrix(R_delta @ R), p
        )

    def solve(self) -> tuple[np.ndarray, bool]:
        """Track the commanded pose for one control step.

        Returns:
            The joint targets and whether the command was clipped: the QP failed (the IK held
            still) or anti-windup pulled the target back.
        """
        self.hand_task.set_target(self.T_world_target)
        dt = self.control_dt / self.n_iterations
        start = time.perf_counter()
        failed = False
        for _ in range(self.n_iterations):
            try:
                v = mink.solve_ik(
                    self.configuration, self.tasks, dt, "daqp", damping=1e-3, limits=self.limits
                )
            except mink.NoSolutionFound:
                # Conflicting limit rows (rare, near two obstacles): holding still is safe.
                failed = True
                v = np.zeros(self.model.nv)
            self.configuration.integrate_inplace(v, dt)
        self.last_solve_ms = (time.perf_counter() - start) * 1e3
        self.qp_failures += int(failed)
        wound_up = self._limit_lead()
        return self.robot_qpos(), failed or wound_up

    def _limit_lead(self) -> bool:
        """Anti-windup: keep the target within ``max_lead`` of the reached pose."""
        reached = self.hand_pose()
        p_reached, p_target = reached.translation(), self.T_world_target.translation()
        offset = p_target - p_reached
        dist = float(np.linalg.norm(offset))
        clipped = dist > self.max_lead[0]
        if clipped:
            p_target = p_reached + offset * (self.max_lead[0] / dist)
        R_reached = reached.rotation()
        w = (R_reached.inverse() @ self.T_world_target.rotation()).log()
        angle = float(np.linalg.norm(w))
        R_target = self.T_world_target.rotation()
        if angle > self.max_lead[1]:
            R_target = R_reached @ mink.SO3.exp(w * (self.max_lead[1] / angle))
            clipped = True
        if clipped:
            self.T_world_target = mink.SE3.from_rotation_and_translation(R_target, p_target)
        return clipped

    def distance(self, geom_a: str, geom_b: str, cutoff: float = 0.5) -> float:
        """Signed distance (m) between two geoms of the IK model at the current solution."""
        m, d = self.model, self.configuration.data
        return float(
            mujoco.mj_geomDistance(m, d, m.geom(geom_a).id, m.geom(geom_b).id, cutoff, None)
        )
