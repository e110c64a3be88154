"""The built-in simulator as a robot on the client side of a policy server.

:func:`run_trials` drives mmil's simulator through a :class:`~mmil.serving.client.ChunkRunner`
exactly as a robot's control loop would: each control step it sends the cameras and proprio
(``observation_message``), executes the action it gets back and, with ``realtime``, keeps the
control rate (the env's step time counts into the period, as a robot's actuation would). The
trials are ``mmil.eval``'s (:func:`mmil.evaluation.trial_seeds.trial_seed` of the same base
seed, variant and index), and each episode's noise is seeded by its trial seed as
``mmil.eval --noise episode`` does, so with ``refill_at=0`` every trial retraces the in-process
evaluation's. Unlike the torch-free client, this module needs the simulator (torch, MuJoCo).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from mmil.keys import EPISODE_SEED, NEXT, PROPRIO, SUCCESS, rgb_key, robot_mask_key

from .client import ChunkRunner
from .contract import PolicyContract


def observation_message(td: TensorDictBase, contract: PolicyContract) -> dict[str, Any]:
    """An env observation (mmil keys) -> the wire observation the contract asks for (with the
    robot's own mask where the env renders it, as the evaluation's tracker uses it)."""
    cams = {}
    for cam in contract.cameras:
        entry = {"rgb": td.get(rgb_key(cam)).cpu().numpy()}
        robot = td.get(robot_mask_key(cam), None)
        if robot is not None:
            entry["robot_mask"] = robot.cpu().numpy()
        cams[cam] = entry
    return {"cameras": cams, "proprio": td.get(PROPRIO).cpu().numpy().astype(np.float32)}


@dataclass
class TrialOutcome:
    """One trial driven through the server.

    Attributes:
        trial: its index; seed: its env seed; success; length: control steps;
        waits: steps that waited for a chunk (the first excluded); wait_s: their time;
        latency_s: each chunk's round trip; stale_steps: actions skipped per installed chunk.
    """

    trial: int
    seed: int
    success: bool
    length: int
    waits: int
    wait_s: float
    latency_s: list[float]
    stale_steps: list[int]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def run_trials(
    runner: ChunkRunner,
    env: Any,
    seeds: list[int],
    realtime: bool = False,
    control_hz: float | None = None,
) -> list[TrialOutcome]:
    """Run one episode per seed of ``env`` (an mmil env) with actions from ``runner``.

    Args:
        runner: the client's chunk runner.
        env: an env of the served task and image size (with ``masks=True`` for a tracked run).
        seeds: the trials' env seeds.
        realtime: keep the control rate (``control_hz``, default the contract's) in wall time.
        control_hz: the rate for ``realtime``.
    """
    contract = runner.client.contract
    hz = control_hz or contract.control_hz or 10.0
    period = 1.0 / hz
    outcomes = []
    for trial, seed in enumerate(seeds):
        td = env.reset(TensorDict({EPISODE_SEED: torch.tensor(seed)}, batch_size=[]))
        runner.reset(episode_seed=seed)
        success, length = False, 0
        tick = time.perf_counter()
        while True:
            action = runner.step(observation_message(td, contract))
            td.set("action", torch.from_numpy(np.asarray(action, dtype=np.float32)))
            out = env.step(td)
            nxt = out.get(NEXT)
            length += 1
            success |= bool(nxt.get(SUCCESS).any())
            if bool(nxt.get("done").any()):
                break
            td = nxt
            if realtime:
                tick += period
                pause = tick - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
                else:  # the env itself ran over the period: keep the rate from now on
                    tick = time.perf_counter()
        stats = runner.stats
        outcomes.append(
            TrialOutcome(
                trial=trial,
                seed=seed,
                success=success,
                length=length,
                waits=stats.waits,
                wait_s=stats.wait_s,
                latency_s=list(stats.latency_s),
                stale_steps=list(stats.stale_steps),
            )
        )
    return outcomes
