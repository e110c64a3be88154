"""TensorDict key names shared by every layer of mmil (envs, transforms, policies, trainers).

Use these helpers instead of string literals, so that a key is spelled in exactly one place.

Layout of one environment step (and of one stored demonstration step)::

    ("observation", cam, "rgb")      uint8 [3, H, W]   for cam in CAMERAS
    ("observation", cam, "gt_mask")  bool  [1, H, W]   simulator ground truth of the task objects
    ("observation", cam, "mask")     bool  [1, H, W]   task-region mask from detection + tracking
    ("observation", "proprio")       float32 [P]
    "action"                         float32 [7]       dx, dy, dz, droll, dpitch, dyaw, gripper
    "episode", "step"                int64 []          trajectory id and index within it (demos)
    ("next", "success"), "done", "terminated", "truncated"   owned by TorchRL
"""

from __future__ import annotations

from collections.abc import Iterable

OBSERVATION = "observation"
PROPRIO = (OBSERVATION, "proprio")
ACTION = "action"
EPISODE = "episode"
STEP = "step"
SUCCESS = "success"
NEXT = "next"

HEAD = "head"
IN_HAND = "in_hand"
#: Camera names in a fixed order. ``head`` is the paper's first-person view o_f, ``in_hand`` its o_h.
CAMERAS: tuple[str, ...] = (HEAD, IN_HAND)

#: Dimension of the relative end-effector action: 3 translation, 3 rotation (rpy), 1 gripper.
ACTION_DIM = 7


def rgb_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's RGB image, uint8 [3, H, W]."""
    return (OBSERVATION, camera, "rgb")


def mask_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's task-region mask (True = task-related), bool [1, H, W]."""
    return (OBSERVATION, camera, "mask")


def rgb_aug_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's offline PixMix copies (augmented dataset), uint8 [K, 3, H, W]."""
    return (OBSERVATION, camera, "rgb_aug")


def gt_mask_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's ground-truth task-object mask from the renderer, bool [1, H, W]."""
    return (OBSERVATION, camera, "gt_mask")


def robot_mask_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's robot self-mask (pixels of the robot's own body), bool [1, H, W]."""
    return (OBSERVATION, camera, "robot_mask")


def observation_keys(views: Iterable[str]) -> list[tuple[str, ...]]:
    """Keys a policy reads at each observation step: one RGB key per view, then proprio.

    Examples:
        >>> observation_keys(["head"])
        [('observation', 'head', 'rgb'), ('observation', 'proprio')]
    """
    return [*(rgb_key(camera) for camera in views), PROPRIO]


def attention_key(camera: str) -> tuple[str, str, str]:
    """Key of a camera's spatial-attention map output by the policy, float [1, h, w] in [0, 1]."""
    return ("attention", camera, "map")


#: Per-episode facts the env reports beside the observation (never policy inputs).
INFO = "info"
#: float32 [] robot-to-target distance at reset (the paper stratifies place results at 0.7 m).
INITIAL_DISTANCE = (INFO, "initial_distance")
#: bool [] the physics diverged this step; the episode ends as a failure.
DIVERGED = (INFO, "diverged")
#: bool [] the IK controller clipped or held the commanded motion this step.
IK_CLIPPED = (INFO, "ik_clipped")
#: int64 [] the seed that generated the current episode.
EPISODE_SEED = (INFO, "seed")
