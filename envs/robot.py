"""The HSR-like mobile manipulator, built from primitive geoms with :class:`mujoco.MjSpec`.

Kinematic offsets, joint ranges and velocity limits follow the BSD hsrb4s URDF (the HSR meshes are
CC BY-NC-ND, so only primitives are used): arm_lift at z 0.340 (0-0.69 m), arm_flex at
(0.141, 0.078, 0), arm_roll 0.345 along the arm, the palm 0.1405 past the wrist, and the torso
(which carries the head) rising at half the arm_lift travel.

Frames: the base moves holonomically (slide x, slide y, hinge yaw); at zero joint angles the arm
points up, and negative ``arm_flex``/``wrist_flex`` tilt it forward. The hand site ``grasp_site``
sits between the finger pads; its z axis is the approach direction and its y axis the direction
in which the fingers open.

Every robot geom lives in geom group :data:`ROBOT_GEOM_GROUP`, so the renderer can tell robot
pixels from the world (the self-mask of the mask tracker). Collision bits: world geoms collide
with everything, the robot body (base, torso, head) with world and arm, the arm with world and
body, so the arm never self-collides and the body never collides with itself.
"""

from __future__ import annotations

import mujoco
import numpy as np

#: Geom group of every robot geom (renderers show groups 0-2 by default).
ROBOT_GEOM_GROUP = 2
#: Joints the whole-body IK drives, in this order (base first, then the 5-DoF arm).
IK_JOINTS: tuple[str, ...] = (
    "base_x",
    "base_y",
    "base_yaw",
    "arm_lift",
    "arm_flex",
    "arm_roll",
    "wrist_flex",
    "wrist_roll",
)
BASE_JOINTS = IK_JOINTS[:3]
ARM_JOINTS = IK_JOINTS[3:]
HEAD_JOINTS: tuple[str, ...] = ("head_pan", "head_tilt")
FINGER_JOINTS: tuple[str, ...] = ("hand_l_finger", "hand_r_finger")
HAND_SITE = "grasp_site"
BASE_BODY = "base_link"
#: Joint speed limits (rad/s or m/s). The arm's come from the URDF; the real HSR base tops out
#: near 0.22 m/s, 0.3 m/s keeps the scripted experts short.
VELOCITY_LIMITS: dict[str, float] = {
    "base_x": 0.3,
    "base_y": 0.3,
    "base_yaw": 1.0,
    "arm_lift": 0.2,
    "arm_flex": 1.2,
    "arm_roll": 2.0,
    "wrist_flex": 1.5,
    "wrist_roll": 1.5,
}
#: Finger travel (m, per finger) commanded for an open gripper; 0 is fully closed.
GRIPPER_OPEN = 0.05
FINGER_RANGE = (0.0, 0.055)
#: The torso (and with it the head) rises at this fraction of the arm_lift travel, as on the HSR.
TORSO_RATIO = 0.5

#: Geoms of the hand and the arm (for the IK collision limit and contact checks).
HAND_GEOMS: tuple[str, ...] = ("wrist", "palm", "l_finger", "r_finger", "l_pad", "r_pad")
ARM_GEOMS: tuple[str, ...] = ("arm_carriage", "upper_arm", "arm_roll_housing")
BODY_GEOMS: tuple[str, ...] = ("base_body", "base_bumper", "torso", "neck", "head", "head_top")
PAD_GEOMS: tuple[str, ...] = ("l_pad", "r_pad")

_WORLD_BITS = (1, 7)
_BODY_BITS = (2, 5)
_ARM_BITS = (4, 3)

_WHITE = (0.88, 0.88, 0.88, 1.0)
_GREY = (0.3, 0.3, 0.32, 1.0)
_DARK = (0.15, 0.15, 0.16, 1.0)
_RED = (0.75, 0.12, 0.1, 1.0)


def _geom(
    body: mujoco.MjsBody,
    name: str,
    kind: mujoco.mjtGeom,
    size: tuple[float, ...],
    rgba: tuple[float, ...],
    bits: tuple[int, int],
    **kw: object,
) -> mujoco.MjsGeom:
    # Padded to three values: MjSpec before mujoco 3.3.1 refuses a shorter size.
    size3 = [*size, *[0.0] * (3 - len(size))]
    geom = body.add_geom(name=name, type=kind, size=size3, rgba=list(rgba), **kw)
    geom.contype, geom.conaffinity = bits
    geom.group = ROBOT_GEOM_GROUP
    return geom


def _hinge(body: mujoco.MjsBody, name: str, axis: tuple[float, ...], lo: float, hi: float, **kw):
    return body.add_joint(
        name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(axis), range=[lo, hi], **kw
    )


def _slide(body: mujoco.MjsBody, name: str, axis: tuple[float, ...], lo: float, hi: float, **kw):
    return body.add_joint(
        name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis), range=[lo, hi], **kw
    )


def _add_base(world: mujoco.MjsBody) -> mujoco.MjsBody:
    box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
    base = world.add_body(name=BASE_BODY, mass=50.0, ipos=[0, 0, 0.15], inertia=[1.5, 1.5, 1.2])
    base.explicitinertial = True
    # Unbounded planar joints: the ranges are wide bounds for the IK's ConfigurationLimit.
    _slide(base, "base_x", (1, 0, 0), -10.0, 10.0, damping=50.0)
    _slide(base, "base_y", (0, 1, 0), -10.0, 10.0, damping=50.0)
    _hinge(base, "base_yaw", (0, 0, 1), -2 * np.pi, 2 * np.pi, damping=20.0)
    _geom(base, "base_body", cyl, (0.20, 0.12), _WHITE, _BODY_BITS, pos=[0, 0, 0.14])
    _geom(base, "base_bumper", cyl, (0.205, 0.02), _DARK, _BODY_BITS, pos=[0, 0, 0.04])
    _geom(base, "torso", box, (0.06, 0.09, 0.24), _WHITE, _BODY_BITS, pos=[-0.06, 0, 0.50])
    base.add_site(name="base_site", pos=[0, 0, 0], size=[0.01, 0, 0], group=4)
    return base


def _add_head(base: mujoco.MjsBody) -> None:
    box = mujoco.mjtGeom.mjGEOM_BOX
    torso = base.add_body(name="torso_lift_link", pos=[0, 0, 0.752], gravcomp=1.0)
    _slide(torso, "torso_lift", (0, 0, 1), 0.0, 0.345, damping=100.0, armature=1.0)
    _geom(torso, "neck", box, (0.04, 0.06, 0.14), _GREY, _BODY_BITS, pos=[-0.06, 0, -0.10])
    pan = torso.add_body(
        name="head_pan_link", gravcomp=1.0, mass=0.5, ipos=[0, 0, 0.02], inertia=[1e-3] * 3
    )
    pan.explicitinertial = True
    _hinge(pan, "head_pan", (0, 0, 1), -3.84, 1.75, damping=1.0, armature=0.05)
    tilt = pan.add_body(name="head_tilt_link", pos=[0.02, 0, 0], gravcomp=1.0)
    # Positive tilt looks up (axis -y), as on the HSR.
    _hinge(tilt, "head_tilt", (0, -1, 0), -1.57, 0.52, damping=1.0, armature=0.05)
    _geom(tilt, "head", box, (0.05, 0.11, 0.05), _DARK, _BODY_BITS, pos=[-0.03, 0, 0.07])
    _geom(tilt, "head_top", box, (0.06, 0.08, 0.03), _DARK, _BODY_BITS, pos=[-0.07, 0, 0.16])
    # Camera x = image right (-y of the head), y = image up: it looks along +x of the head.
    tilt.add_camera(name="head", pos=[0.03, 0, 0.07], xyaxes=[0, -1, 0, 0, 0, 1], fovy=45.0)


def _add_arm(base: mujoco.MjsBody) -> mujoco.MjsBody:
    box, cyl = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CYLINDER
    capsule = mujoco.mjtGeom.mjGEOM_CAPSULE
    lift = base.add_body(name="arm_lift_link", pos=[0, 0, 0.340], gravcomp=1.0)
    _slide(lift, "arm_lift", (0, 0, 1), 0.0, 0.69, damping=100.0, armature=1.0)
    # A slim carriage on the arm's side, so it hides little of the head camera's view.
    _geom(lift, "arm_carriage", box, (0.07, 0.03, 0.04), _RED, _ARM_BITS, pos=[0.07, 0.07, 0])
    flex = lift.add_body(name="arm_flex_link", pos=[0.141, 0.078, 0], gravcomp=1.0)
    _hinge(flex, "arm_flex", (0, -1, 0), -2.62, 0.0, damping=5.0, armature=0.2)
    _geom(flex, "upper_arm", capsule, (0.045,), _WHITE, _ARM_BITS, fromto=[0, 0, 0, 0.005, 0, 0.3])
    roll = flex.add_body(name="arm_roll_link", pos=[0.005, 0, 0.345], gravcomp=1.0)
    _hinge(roll, "arm_roll", (0, 0, 1), -2.09, 3.84, damping=2.0, armature=0.05)
    _geom(roll, "arm_roll_housing", cyl, (0.04, 0.03), _GREY, _ARM_BITS, pos=[0, 0, -0.02])
    wflex = roll.add_body(
        name="wrist_flex_link", gravcomp=1.0, mass=0.3, ipos=[0, 0, 0.02], inertia=[5e-4] * 3
    )
    wflex.explicitinertial = True
    _hinge(wflex, "wrist_flex", (0, -1, 0), -1.92, 1.22, damping=1.0, armature=0.05)
    wroll = wflex.add_body(name="wrist_roll_link", gravcomp=1.0)
    _hinge(wroll, "wrist_roll", (0, 0, 1), -1.92, 3.67, damping=0.5, armature=0.02)
    _geom(wroll, "wrist", cyl, (0.035, 0.04), _GREY, _ARM_BITS, pos=[0, 0, 0.06])
    return wroll


def _add_hand(wrist: mujoco.MjsBody) -> None:
    box = mujoco.mjtGeom.mjGEOM_BOX
    palm = wrist.add_body(name="hand_palm_link", pos=[0.012, 0, 0.1405], gravcomp=1.0)
    _geom(palm, "palm", box, (0.03, 0.06, 0.02), _DARK, _ARM_BITS, pos=[0, 0, -0.02])
    # Looks along the approach axis (+z of the palm), image up = +x of the palm.
    palm.add_camera(name="in_hand", pos=[0.039, 0, 0.0], xyaxes=[0, 1, 0, 1, 0, 0], fovy=75.0)
    palm.add_site(name=HAND_SITE, pos=[0, 0, 0.065], size=[0.008, 0, 0], group=4)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        finger = palm.add_body(name=f"hand_{side}_finger_link", gravcomp=1.0)
        _slide(
            finger, f"hand_{side}_finger", (0, sign, 0), *FINGER_RANGE, damping=5.0, armature=0.01
        )
        _geom(
            finger, f"{side}_finger", box, (0.012, 0.005, 0.045), _GREY, _ARM_BITS,
            pos=[0, 0.009 * sign, 0.045],
        )  # fmt: skip
        # High-friction, stiff, condim-4 pads: with an elliptic cone they hold a 0.4 kg bottle
        # with < 1 mm slip (the sketch's grasp sweep).
        _geom(
            finger, f"{side}_pad", box, (0.012, 0.002, 0.035), (0.85, 0.35, 0.3, 1.0), _ARM_BITS,
            pos=[0, 0.002 * sign, 0.06], condim=4, friction=[1.5, 0.02, 0.001],
            solref=[0.005, 1.0], solimp=[0.95, 0.99, 0.001, 0.5, 2.0],
        )  # fmt: skip


def _position_servo(act: mujoco.MjsActuator, kp: float, dampratio: float = 1.0) -> None:
    """A position servo of gain ``kp`` and damping ratio ``dampratio``.

    ``MjsActuator.set_to_position`` does this since mujoco 3.3.1; before it (mujoco 3.3.0, which
    the metaworld extra installs) the same parameters are written by hand: affine bias
    ``-kp * q``, and a positive ``biasprm[2]``, which the compiler reads as a damping ratio.
    """
    if hasattr(act, "set_to_position"):
        act.set_to_position(kp=kp, dampratio=dampratio)
        return
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.gainprm[0] = kp
    act.biasprm[0], act.biasprm[1], act.biasprm[2] = 0.0, -kp, dampratio


def _add_actuators(spec: mujoco.MjSpec) -> None:
    # (target, kp, force limit): stiff enough for ~2 mm tracking with gravcomp on the arm.
    gains = {
        "base_x": (200000.0, 5000.0),
        "base_y": (200000.0, 5000.0),
        "base_yaw": (20000.0, 1500.0),
        "arm_lift": (20000.0, 2000.0),
        "arm_flex": (2000.0, 300.0),
        "arm_roll": (500.0, 100.0),
        "wrist_flex": (300.0, 60.0),
        "wrist_roll": (200.0, 60.0),
        "torso_lift": (10000.0, 2000.0),
        "head_pan": (100.0, 50.0),
        "head_tilt": (100.0, 50.0),
    }
    for joint, (kp, force) in gains.items():
        act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        _position_servo(act, kp)
        act.forcelimited, act.forcerange = True, [-force, force]
    # One actuator closes both fingers through their mean (a tendon) while an equality keeps them
    # symmetric: ~25 N of grip, enough for the pads' friction to hold the bottle.
    split = spec.add_tendon(name="hand_split")
    for joint in FINGER_JOINTS:
        split.wrap_joint(joint, 0.5)
    couple = spec.add_equality(
        name="finger_couple",
        type=mujoco.mjtEq.mjEQ_JOINT,
        objtype=mujoco.mjtObj.mjOBJ_JOINT,
        name1=FINGER_JOINTS[0],
        name2=FINGER_JOINTS[1],
        solref=[0.005, 1.0],
    )
    # q1 = q2: the polynomial's linear coefficient. Set in place, as the length of ``data`` is
    # mujoco's (11 values in 3.3.0, 12 later).
    couple.data[:5] = [0, 1, 0, 0, 0]
    grip = spec.add_actuator(
        name="gripper", target="hand_split", trntype=mujoco.mjtTrn.mjTRN_TENDON
    )
    _position_servo(grip, 1500.0)
    grip.ctrllimited, grip.ctrlrange = True, list(FINGER_RANGE)
    grip.forcelimited, grip.forcerange = True, [-25.0, 25.0]


def add_robot(spec: mujoco.MjSpec) -> None:
    """Add the robot (bodies, joints, cameras, actuators) to ``spec`` at the world origin.

    Args:
        spec: the scene being built; its world body receives ``base_link``.

    Examples:
        >>> spec = mujoco.MjSpec()
        >>> add_robot(spec)
        >>> model = spec.compile()
        >>> model.camera("head").id >= 0 and model.camera("in_hand").id >= 0
        True
    """
    # Every angle here is in radians (MjSpec defaults to degrees, as MJCF does).
    spec.compiler.degree = False
    base = _add_base(spec.worldbody)
    _add_head(base)
    _add_hand(_add_arm(base))
    _add_actuators(spec)
