"""Meta-World v3 tasks as mmil environments, under visual factors (``pip install 'mmil[metaworld]'``).

:class:`MetaWorldEnv` is a native TorchRL ``EnvBase`` around one Meta-World v3 task (the Sawyer
arm, its 4-D action and Meta-World's own scripted expert in ``metaworld.policies``), with mmil's
keys (``docs/METAWORLD.md``)::

    ("observation", "scene" | "gripper", "rgb")         uint8 [3, H, W]
    ("observation", "scene" | "gripper", "gt_mask")     bool [1, H, W]  (masks=True) task objects
    ("observation", "scene" | "gripper", "robot_mask")  bool [1, H, W]  (masks=True) the arm
    ("observation", "proprio")    float32 [4]   end-effector x, y, z and the gripper opening
    "action"                      float32 [4]   Meta-World's: dx, dy, dz, gripper effort in [-1, 1]
    ("info", "seed")              int64 []      the episode seed
    ("info", "initial_distance")  float32 []    hand to the task object at reset (m)
    ("next", "success")           bool [1]      Meta-World's ``info["success"]``; it ends the episode

``scene`` is a fixed camera added to the model (front right of the table, looking at the
workspace), ``gripper`` is Meta-World's ``gripperPOV`` camera on the hand.

Episodes: the episode seed seeds Meta-World's own sampler of the task's object and goal positions
(its ``_random_reset_space``, from which ``metaworld.MT1`` draws its 50 tasks), so an episode of
seed ``s`` is the same every time, under every variant, and any number of distinct episodes
exist (``MT1``'s fixed list of 50 would make the training demos and the test trials overlap).

Variants (:data:`VARIANTS`, the ``variant=`` of :func:`make_env`): ``id`` (Meta-World's scene
plus the ``scene`` camera) and, after Factor World (Xie et al., CoRL 2023), one visual factor at
strength 1 or 2 each: ``floor_texture_N``, ``table_texture_N``, ``light_N`` (intensity and colour),
``camera_pose_N`` (the scene camera moved), ``distractors_N`` (static shapes on the table that
nothing collides with) and ``object_texture_N`` (the task objects' surface). Each is an edit of the
task's ``mujoco.MjSpec`` before it compiles (procedural textures, :mod:`mmil.envs.textures`), and
none changes the physics: the same seed gives the same object poses and the same expert actions.

``metaworld`` is imported inside the functions that need it, so ``import mmil.envs.metaworld``
works without the extra.
"""

from __future__ import annotations

from .env import (
    ACTION_DIM,
    ACTION_NAMES,
    CAMERAS,
    DEFAULT_MAX_STEPS,
    PROPRIO_NAMES,
    ROBOT_BODY,
    SHADOW_SIZE,
    TASK_FACTORIES,
    TASK_OBJECTS,
    TASKS,
    MetaWorldEnv,
    MetaWorldExpert,
    button_press,
    drawer_open,
    make_env,
    pick_place,
)
from .factors import FACTORS, ID_VARIANT, STRENGTHS, VARIANTS, FactorVariant

__all__ = [
    "ACTION_DIM",
    "ACTION_NAMES",
    "CAMERAS",
    "DEFAULT_MAX_STEPS",
    "FACTORS",
    "ID_VARIANT",
    "PROPRIO_NAMES",
    "ROBOT_BODY",
    "SHADOW_SIZE",
    "STRENGTHS",
    "TASKS",
    "TASK_FACTORIES",
    "TASK_OBJECTS",
    "VARIANTS",
    "FactorVariant",
    "MetaWorldEnv",
    "MetaWorldExpert",
    "button_press",
    "drawer_open",
    "make_env",
    "pick_place",
]
