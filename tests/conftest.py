"""Session set-up shared by every test module.

Importing :mod:`mmil` first chooses headless EGL rendering (``MUJOCO_GL=egl``) before any test
module imports mujoco or ``torchrl.envs``: MuJoCo fixes its OpenGL backend on first import, so
whichever module pytest collected first would otherwise decide it for the whole session.
"""

import mmil  # noqa: F401
