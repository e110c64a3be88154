"""Tiny stand-ins for the sim env and the policy, for the evaluation tests.

``FakeTaskEnv`` follows the env contract of docs/ARCHITECTURE.md (batch-less, nested camera
keys, info keys, per-reset seed via ``EPISODE_SEED``) with trivial dynamics: the episode of seed s
succeeds after ``3 + s % 4`` steps unless ``s % 3 == 0``, which runs into the step limit.
"""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import os

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from mmil.errors import SimulationError
from mmil.keys import (
    ACTION,
    ACTION_DIM,
    CAMERAS,
    DIVERGED,
    EPISODE_SEED,
    IK_CLIPPED,
    INITIAL_DISTANCE,
    PROPRIO,
    SUCCESS,
    attention_key,
    rgb_key,
)

MAX_STEPS = 10


def expected_outcome(seed: int, diverge: bool = False) -> tuple[bool, int]:
    """(success, length) the fake env gives an episode of ``seed``."""
    if diverge:
        return False, 2
    if seed % 3 == 0:
        return False, MAX_STEPS
    return True, 3 + seed % 4


class FakeTaskEnv(EnvBase):
    """Batch-less fake task env; ``diverge=True`` makes every episode's physics blow up at step 2,
    ``crash_seed`` kills the worker process when an episode with that seed starts,
    ``raise_seed`` raises a ``SimulationError`` on the first step of that seed's episode."""

    def __init__(
        self,
        image_size=(12, 16),
        diverge: bool = False,
        crash_seed: int | None = None,
        proprio_dim: int = 8,
        raise_seed: int | None = None,
    ):
        super().__init__(batch_size=torch.Size([]))
        self.image_size = tuple(image_size)
        self.diverge = diverge
        self.crash_seed = crash_seed
        self.raise_seed = raise_seed
        h, w = self.image_size
        obs = {rgb_key(c): Bounded(0, 255, (3, h, w), dtype=torch.uint8) for c in CAMERAS}
        obs[PROPRIO] = Unbounded((proprio_dim,))
        self.proprio_dim = proprio_dim
        obs[INITIAL_DISTANCE] = Unbounded(())
        obs[EPISODE_SEED] = Unbounded((), dtype=torch.int64)
        obs[DIVERGED] = Unbounded((), dtype=torch.bool)
        obs[IK_CLIPPED] = Unbounded((), dtype=torch.bool)
        self.observation_spec = Composite(obs)
        self.action_spec = Bounded(-1.0, 1.0, (ACTION_DIM,))
        self.reward_spec = Unbounded((1,))
        self.full_done_spec = Composite(
            done=Unbounded((1,), dtype=torch.bool),
            terminated=Unbounded((1,), dtype=torch.bool),
            truncated=Unbounded((1,), dtype=torch.bool),
            success=Unbounded((1,), dtype=torch.bool),
        )
        self._seed = 0
        self._t = 0

    def _obs(self) -> TensorDict:
        h, w = self.image_size
        g = torch.Generator().manual_seed(self._seed)
        td = TensorDict(
            {
                rgb_key(c): torch.randint(0, 256, (3, h, w), generator=g, dtype=torch.uint8)
                for c in CAMERAS
            },
            batch_size=[],
        )
        td.set(PROPRIO, torch.full((self.proprio_dim,), float(self._t)))
        td.set(INITIAL_DISTANCE, torch.tensor(0.5 + (self._seed % 5) / 10))
        td.set(EPISODE_SEED, torch.tensor(self._seed, dtype=torch.int64))
        td.set(DIVERGED, torch.tensor(False))
        td.set(IK_CLIPPED, torch.tensor(False))
        return td

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if tensordict is not None and EPISODE_SEED in tensordict.keys(True):
            self._seed = int(tensordict.get(EPISODE_SEED))
        else:
            self._seed += 1
        if self.crash_seed is not None and self._seed == self.crash_seed:
            os._exit(3)
        self._t = 0
        td = self._obs()
        for key in ("done", "terminated", "truncated", SUCCESS):
            td.set(key, torch.zeros(1, dtype=torch.bool))
        return td

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._seed == self.raise_seed:
            raise SimulationError(f"fake physics blew up in the episode of seed {self._seed}")
        self._t += 1
        success, length = expected_outcome(self._seed, self.diverge)
        ended = self._t >= length
        td = self._obs()
        td.set("reward", torch.zeros(1))
        td.set(SUCCESS, torch.tensor([ended and success]))
        td.set("terminated", torch.tensor([ended and (success or self.diverge)]))
        td.set("truncated", torch.tensor([ended and not success and not self.diverge]))
        td.set("done", torch.tensor([ended]))
        td.set(DIVERGED, torch.tensor(self.diverge and ended))
        td.set(IK_CLIPPED, torch.tensor(False))
        return td

    def _set_seed(self, seed: int | None) -> None:
        self._seed = int(seed or 0)


def make_fake_env(
    task: str = "pick_bottle_from_shelf",
    variant: str = "id",
    image_size=(12, 16),
    seed: int | None = None,
    **kwargs,
) -> FakeTaskEnv:
    """Picklable factory with ``make_env``'s signature (what ``ParallelEnv`` workers call)."""
    return FakeTaskEnv(image_size=image_size, **kwargs)


class FakePolicy(torch.nn.Module):
    """Random actions plus, if ``attention`` is set, a constant attention map per camera."""

    def __init__(self, attention: bool = False) -> None:
        super().__init__()
        self.attention = attention

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set(ACTION, torch.rand(*td.batch_size, ACTION_DIM) * 2 - 1)
        if self.attention:
            for cam in CAMERAS:
                td.set(attention_key(cam), torch.full((*td.batch_size, 1, 3, 4), 0.5))
        return td
