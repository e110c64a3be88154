"""Session set-up shared by every test module.

Importing :mod:`mmil` first chooses headless EGL rendering (``MUJOCO_GL=egl``) before any test
module imports mujoco or ``torchrl.envs``: MuJoCo fixes its OpenGL backend on first import, so
whichever module pytest collected first would otherwise decide it for the whole session.
"""

import mmil  # noqa: F401  (must stay the first import)

# isort: split
import pytest
import torch


@pytest.fixture(autouse=True)
def _one_intra_op_thread():
    # Tests use tiny tensors: extra intra-op threads only oversubscribe the 2 CI cores (two
    # threads on a busy 2-core machine ran the policy tests 50x slower than one).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
