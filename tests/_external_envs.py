"""Outside environments for the ``--env`` tests: a gymnasium env in its own key names.

``Reach`` is a gymnasium env with a dict observation (two channels-last cameras ``front`` and
``wrist`` of another size than the policy's, a float64 ``agent_pos``) whose episode outcome
follows from its seed: after a seeded reset it draws ``k`` in 2..4 and whether it succeeds; a
successful episode reports ``info["is_success"]`` at step ``k``, a failed one runs into the step
limit ``MAX_STEPS`` (truncation).
"""

from __future__ import annotations

import gymnasium
import numpy as np
from _eval_fakes import FakeTaskEnv

MAX_STEPS = 6
SHAPE = (20, 24)


class Reach(gymnasium.Env):
    def __init__(self, variant: str = "default", proprio_dim: int = 9) -> None:
        h, w = SHAPE
        self.variant = variant
        pixels = gymnasium.spaces.Box(0, 255, (h, w, 3), dtype=np.uint8)
        self.observation_space = gymnasium.spaces.Dict(
            {
                "front": pixels,
                "wrist": pixels,
                "agent_pos": gymnasium.spaces.Box(-np.inf, np.inf, (proprio_dim,), np.float64),
            }
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (7,), dtype=np.float32)
        self._t = 0
        self._k = 2
        self._wins = True

    def _obs(self) -> dict:
        shade = (40 * self._k + 10 * self._t) % 256
        image = np.full((*SHAPE, 3), shade, dtype=np.uint8)
        return {"front": image, "wrist": image.copy(), "agent_pos": np.full(9, self._t, float)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._k = int(self.np_random.integers(2, 5))
        self._wins = bool(self.np_random.integers(0, 2)) or self.variant == "easy"
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        success = self._wins and self._t >= self._k
        truncated = not success and self._t >= MAX_STEPS
        info = {"is_success": success}
        return self._obs(), float(success), success, truncated, info


def make_reach(variant: str = "default", image_size=None):
    return Reach(variant)


def make_reach_without_variants(seed=None):
    return Reach()


gymnasium.register("MmilTestReach-v0", entry_point=Reach)


def make_reach_id():
    return "MmilTestReach-v0"


def make_fake_task_env(image_size):
    """A TorchRL env that already speaks mmil's keys (success among its done keys)."""
    return FakeTaskEnv(image_size=image_size, proprio_dim=9)


def make_fake_env_of_task(task, image_size):
    """:func:`make_fake_task_env` of a factory that needs its task."""
    if task != "reach":
        raise ValueError(f"no task {task!r}; this factory has one task, 'reach'")
    return make_fake_task_env(image_size)


def make_fake_env_without_success(image_size):
    env = FakeTaskEnv(image_size=image_size, proprio_dim=9)
    done = env.full_done_spec.clone()
    del done["success"]
    env.full_done_spec = done
    return env


def make_nothing():
    return 42


KEY_MAP = (
    ("front", "observation.head.rgb"),
    ("wrist", "observation.in_hand.rgb"),
    ("agent_pos", "observation.proprio"),
)


def make_reach_for_task(task, variant="default", image_size=None):
    """A factory that needs its task (as ``mmil.envs.metaworld:make_env`` does)."""
    if task != "reach":
        raise ValueError(f"no task {task!r}; this factory has one task, 'reach'")
    return Reach(variant)


def make_sim_with_expert(task, variant="id", image_size=(96, 128)):
    """The built-in simulator behind the ``--env`` door: a factory with a task, variants and a
    scripted expert, as another simulator's adapter has (``TrainConfig.env``)."""
    from mmil.envs import make_env
    from mmil.envs.experts import make_expert

    env = make_env(task, variant, image_size=image_size)
    env.scripted_expert = lambda: make_expert(task)
    return env


class BlockingReach(Reach):
    """``Reach`` whose ``step`` blocks from step ``block_at`` of an episode on (a hung simulator)."""

    def __init__(self, block_at: int) -> None:
        super().__init__()
        self.block_at = block_at

    def step(self, action):
        if self._t + 1 >= self.block_at:
            import time

            time.sleep(3600)
        return super().step(action)


def make_reach_blocking_at_once():
    return BlockingReach(block_at=1)


def make_reach_blocking_later():
    return BlockingReach(block_at=3)


def make_raising(variant="default"):
    raise RuntimeError("simulator licence expired")


def make_needing_a_path(path):
    return Reach()


def make_unknown_gym_id():
    return "NoSuchEnv-v9"


class NanReach(Reach):
    """``Reach`` whose ``agent_pos`` turns NaN from step ``nan_at`` of an episode on."""

    def __init__(self, nan_at: int) -> None:
        super().__init__()
        self.nan_at = nan_at

    def _obs(self) -> dict:
        obs = super()._obs()
        if self._t >= self.nan_at:
            obs["agent_pos"] = np.full_like(obs["agent_pos"], np.nan)
        return obs


def make_reach_nan_at_reset():
    return NanReach(nan_at=0)


def make_reach_nan_later():
    return NanReach(nan_at=2)


#: What the hint-taking factories below were called with (the tests read it).
HINTS_SEEN: list[dict] = []


def make_reach_taking_hints(variant="default", *, masks=True, render_every=None):
    """A factory that names the rendering hints in its signature (as Meta-World's does)."""
    HINTS_SEEN.append({"masks": masks, "render_every": render_every})
    return Reach(variant)


def make_reach_forwarding_kwargs(variant="default", **kwargs):
    """A factory that forwards its **kwargs: it must not receive the rendering hints."""
    HINTS_SEEN.append(dict(kwargs))
    return Reach(variant)
