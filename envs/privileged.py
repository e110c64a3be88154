"""Privileged simulator state for scripted experts and metrics (never a policy input).

:func:`privileged_state` returns world poses of everything that matters; :func:`delta_to` turns a
desired world hand pose into the 7-D relative action's first six entries (base frame, clipped to
a per-step size), measured from the IK's *commanded* hand pose, so that repeated calls converge on
the goal exactly as a policy's actions would.

Examples:
    >>> from mmil.envs import make_env
    >>> env = make_env("pick_bottle_from_shelf", seed=0)
    >>> _ = env.reset()
    >>> state = privileged_state(env)
    >>> sorted(state)[:3]
    ['base_pose', 'command_hand_pos', 'command_hand_rot']
"""

from __future__ import annotations

import mink
import numpy as np
from torchrl.envs import EnvBase, TransformedEnv

from mmil.errors import ConfigError

from .env import HsrEnv
from .ik import yaw_rotation
from .ik_action import MAX_ROTATION, MAX_TRANSLATION, RelativeEEAction


def unwrap(env: EnvBase) -> tuple[HsrEnv, RelativeEEAction]:
    """The :class:`HsrEnv` and :class:`RelativeEEAction` inside an env from ``make_env``."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    transform = None
    if isinstance(env, TransformedEnv):
        candidates = list(env.transform) if hasattr(env.transform, "__iter__") else [env.transform]
        for t in candidates:
            if isinstance(t, RelativeEEAction):
                transform = t
    if not isinstance(base, HsrEnv) or transform is None:
        raise ConfigError(
            f"{type(env).__name__} is not an env from mmil.envs.make_env (a batch-less "
            "TransformedEnv over HsrEnv with RelativeEEAction); unwrap SerialEnv workers first"
        )
    return base, transform


def privileged_state(env: EnvBase) -> dict[str, object]:
    """World state of an env from :func:`mmil.envs.make_env` after ``reset()``.

    Returns:
        A dict with

        - ``objects``: body name -> (position [3], rotation [3, 3]) of the task objects
          (``bottle``; ``banana``, ``plate``) and of the distractors in use;
        - ``hand_pos``, ``hand_rot``: the physical hand site pose (between the finger pads; its
          z axis is the approach direction, y the opening direction);
        - ``command_hand_pos``, ``command_hand_rot``: the IK's commanded hand pose;
        - ``base_pose``: base (x, y, yaw);
        - ``gripper_opening``: finger travel (m), 0 closed;
        - ``episode``: the :class:`~mmil.envs.tasks.Episode` (seed, start state, distance);
        - ``task``: the :class:`~mmil.envs.tasks.Task` (board height, shelf front...).
    """
    base, transform = unwrap(env)
    sim = base.sim
    names = [*base.episode.objects, *base.task.attached_bodies]
    objects = {name: sim.body_pose(name) for name in names}
    command = transform.ik.T_world_target
    hand_pos, hand_rot = sim.hand_pose()
    return {
        "objects": objects,
        "hand_pos": hand_pos,
        "hand_rot": hand_rot,
        "command_hand_pos": command.translation().copy(),
        "command_hand_rot": command.rotation().as_matrix(),
        "base_pose": sim.base_pose(),
        "gripper_opening": sim.finger_opening(),
        "episode": base.episode,
        "task": base.task,
    }


def delta_to(
    env: EnvBase,
    pos_world: np.ndarray,
    rot_world: np.ndarray,
    max_translation: float = 0.02,
    max_rotation: float = 0.1,
) -> np.ndarray:
    """First six action entries that move the commanded hand towards a world pose.

    Args:
        env: an env from :func:`mmil.envs.make_env`.
        pos_world: goal position of the hand site [3].
        rot_world: goal rotation of the hand site [3, 3].
        max_translation: per-step translation limit (m), at most the action bound (0.05).
        max_rotation: per-step rotation limit (rad), at most the action bound (0.25).

    Returns:
        float64 [6]: (dx, dy, dz, droll, dpitch, dyaw) in the base frame.
    """
    _, transform = unwrap(env)
    ik = transform.ik
    max_translation = min(max_translation, MAX_TRANSLATION)
    max_rotation = min(max_rotation, MAX_ROTATION)
    T = ik.T_world_target
    R_world_base = yaw_rotation(ik.base_yaw())
    dp = R_world_base.T @ (np.asarray(pos_world) - T.translation())
    n = float(np.linalg.norm(dp))
    if n > max_translation:
        dp *= max_translation / n
    R_base_delta = (
        R_world_base.T @ np.asarray(rot_world) @ T.rotation().as_matrix().T @ R_world_base
    )
    w = mink.SO3.from_matrix(R_base_delta).log()
    angle = float(np.linalg.norm(w))
    if angle > max_rotation:
        w *= max_rotation / angle
    rpy = mink.SO3.exp(w).as_rpy_radians()
    return np.r_[dp, rpy.roll, rpy.pitch, rpy.yaw]
