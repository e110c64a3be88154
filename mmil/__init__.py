"""mmil: robust multi-view imitation learning for mobile manipulators.

A TorchRL-based library implementing "Robust Imitation Learning for Mobile Manipulator Focusing on
Task-Related Viewpoints and Regions": a multi-view diffusion policy with per-camera spatial
attention, trained on demonstrations whose non-task regions are overwritten by fractal PixMix.

Subpackages: ``mmil.envs`` (simulated HSR-like robot, tasks, IK action wrapper, experts),
``mmil.transforms`` (masks, fractals, PixMix as TorchRL transforms), ``mmil.policies`` (diffusion
policy, attention, VIB), ``mmil.trainers`` (training loop, checkpoints).
"""

import os as _os

# MuJoCo picks its OpenGL backend when it is first imported (torchrl.envs imports it too), so
# headless EGL rendering must be chosen before any of that happens. A user's choice wins.
_os.environ.setdefault("MUJOCO_GL", "egl")
_os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

__version__ = "0.1.0"
