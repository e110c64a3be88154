"""One client's episode on the policy server: its observation pipeline, history and noise.

The observations a client sends go through what :func:`mmil.evaluation.rollout.worker_env` puts
on an evaluation env, built from the same functions: the test-time masks of a run trained with
``--aug mask`` (:func:`mmil.evaluation.input_masks.masking_transforms`: the t=0 detection at the
first frame of an episode, the tracker at every later frame) and the policy's centre crop. The
session keeps the last To processed observations (the first one repeated To times at an
episode's start, as :class:`mmil.policies.actor.ChunkedActor` does) and a noise generator seeded
from the episode seed exactly as the actor's ``noise="episode"``, so a client that sends the
frames of an evaluation trial gets the actions ``mmil.eval`` would have taken.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose

from mmil.errors import ProtocolError
from mmil.evaluation.input_masks import InputMasking, masking_transforms
from mmil.evaluation.rollout import centre_crop
from mmil.keys import PROPRIO, gt_mask_key, observation_keys, rgb_key, robot_mask_key
from mmil.policies.actor import episode_noise_seed

from .contract import PolicyContract, check_observation

_MASK_KEYS = {"robot_mask": robot_mask_key, "gt_mask": gt_mask_key}


def observation_tensordict(obs: dict[str, Any]) -> TensorDict:
    """A checked wire observation -> mmil's nested keys (batch [])."""
    values: dict[Any, torch.Tensor] = {PROPRIO: torch.from_numpy(np.array(obs["proprio"]))}
    for cam, entry in obs["cameras"].items():
        values[rgb_key(cam)] = torch.from_numpy(np.array(entry["rgb"]))
        for name, key in _MASK_KEYS.items():
            if name in entry:
                values[key(cam)] = torch.from_numpy(np.array(entry[name]))
    return TensorDict(values, batch_size=[])


def _wire_keys(obs: dict[str, Any]) -> set[tuple[str, str]]:
    """The (camera, key) pairs of a checked wire observation, e.g. ("head", "robot_mask")."""
    return {(cam, key) for cam, entry in obs["cameras"].items() for key in entry}


class Session:
    """A client's episode state (see the module docstring).

    Args:
        contract: the served policy's contract (observations are checked against it).
        crop: (h, w) of the policy's input.
        masking: the test-time masks, or None.
        seed: the server's noise seed (``ChunkedActor``'s ``seed``).
        episode_seed: the episode's env seed (None: a per-session counter stands in, as the actor
            uses the env index without one).
        name: the session's id (for messages).
    """

    def __init__(
        self,
        contract: PolicyContract,
        crop: tuple[int, int],
        masking: InputMasking | None,
        seed: int,
        episode_seed: int | None,
        name: str,
    ) -> None:
        self.contract = contract
        self.crop = crop
        self.masking = masking
        self.name = name
        self.generator = torch.Generator(device="cpu")
        key: int | str = episode_seed if episode_seed is not None else f"session/{name}"
        self.generator.manual_seed(episode_noise_seed(seed, key))
        self.history: TensorDict | None = None
        self.pipeline: Compose | None = None
        self._keys: set[tuple[str, str]] | None = None  # the episode's (camera, key) pairs
        self.frames = 0
        self.chunks = 0
        self.last_used = time.monotonic()

    def _build_pipeline(self, first: TensorDict) -> Compose:
        cams = list(self.contract.cameras)
        transforms = []
        if self.masking is not None:
            transforms += masking_transforms(self.masking, set(first.keys(True, True)), cams)
        transforms.append(centre_crop(self.crop, cams))
        return Compose(*transforms)

    def check(self, frames: list[Any]) -> None:
        """Raise :class:`ProtocolError` naming the first of ``frames`` (one request's, oldest
        first) that breaks the contract or carries other optional masks than the episode's first
        frame, before any of them enters the episode (a bad request changes nothing)."""
        keys = self._keys
        for i, obs in enumerate(frames):
            field = f"observations[{i}]"
            check_observation(obs, self.contract, field)
            have = _wire_keys(obs)
            keys = have if keys is None else keys
            if have != keys:
                raise ProtocolError(
                    f"{field} has the camera keys {sorted(have - keys)} more and "
                    f"{sorted(keys - have)} fewer than the episode's first observation: every "
                    "observation of an episode carries the same optional masks",
                    field=field,
                )

    def observe(self, obs: Any) -> None:
        """Run one observation that :meth:`check` passed through the pipeline and append it to
        the history."""
        td = observation_tensordict(obs)
        if self.pipeline is None:
            self.pipeline = self._build_pipeline(td)
            self._keys = _wire_keys(obs)
            td = self.pipeline._reset(td.empty(), td)
        else:
            td = self.pipeline._call(td)
        td = td.select(*observation_keys(self.contract.cameras))
        if self.history is None:
            self.history = td.unsqueeze(0).expand(self.contract.n_obs_steps).clone()
        else:
            self.history = torch.cat([self.history[1:], td.unsqueeze(0)], 0)
        self.frames += 1
        self.last_used = time.monotonic()

    def noise(self) -> torch.Tensor:
        """The next chunk's starting noise [Tp, A] (the actor's per-episode draw)."""
        return torch.randn(
            (self.contract.horizon, self.contract.action_dim), generator=self.generator
        )
