"""Turn collector batches into per-episode records (and video frames) as they stream in.

A collector returns ``[num_envs, T]`` batches in which episodes run on and reset in place; this
module follows each env index through time, accumulates its episode, and emits an
:class:`~mmil.evaluation.results.EpisodeRecord` when the episode ends.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase

from mmil.keys import (
    DIVERGED,
    EPISODE_SEED,
    IK_CLIPPED,
    INITIAL_DISTANCE,
    NEXT,
    SUCCESS,
    attention_key,
    rgb_key,
)

from .results import DIVERGED as R_DIVERGED
from .results import TERMINATED, TIMEOUT, EpisodeRecord


@dataclass
class EpisodeTrace:
    """What a video of one episode needs: per-camera RGB frames and attention maps over time.

    Attributes:
        record: the episode's outcome.
        frames: camera -> list of uint8 (H, W, 3) frames, one per step.
        attention: camera -> list of float (h, w) maps in [0, 1] (only for ``am`` policies).
    """

    record: EpisodeRecord
    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)
    attention: dict[str, list[np.ndarray]] = field(default_factory=dict)


@dataclass
class _Running:
    seed: int | None  # None: the env just finished an episode and its next seed is not seen yet
    length: int = 0
    success: bool = False
    diverged: bool = False
    ik_steps: int = 0
    initial_distance: float | None = None
    frames: dict[str, list[np.ndarray]] = field(default_factory=dict)
    attention: dict[str, list[np.ndarray]] = field(default_factory=dict)


def _flag(batch: TensorDictBase, key, shape: torch.Size) -> np.ndarray:
    value = batch.get(key, None)
    if value is None:
        return np.zeros(tuple(shape), dtype=bool)
    return value.reshape(*shape, -1).any(-1).cpu().numpy()


class EpisodeTracker:
    """Follows the episodes of ``num_envs`` envs through successive collector batches.

    Args:
        seed_to_trial: trial index of every seed that belongs to the evaluation; episodes whose
            seed is not in it (spares, repeats) are dropped.
        cameras: cameras whose frames may be recorded.
        record_trials: trial indices whose frames to keep for videos.
        on_record: called with each finished record and its trace (or ``None``).

    Examples:
        >>> tracker = EpisodeTracker({123: 0}, cameras=("head",), record_trials=set())
        >>> tracker.finished
        {}
    """

    def __init__(
        self,
        seed_to_trial: Mapping[int, int],
        cameras: tuple[str, ...],
        record_trials: set[int],
        on_record: Callable[[EpisodeRecord, EpisodeTrace | None], None] | None = None,
    ) -> None:
        self.seed_to_trial = dict(seed_to_trial)
        self.cameras = cameras
        self.record_trials = record_trials
        self.on_record = on_record
        self.finished: dict[int, EpisodeRecord] = {}
        self.traces: dict[int, EpisodeTrace] = {}
        self._running: dict[int, _Running] = {}

    def running_trials(self) -> dict[int, int]:
        """env index -> trial index of the evaluation episode it is running now."""
        out = {}
        for env, run in self._running.items():
            trial = None if run.seed is None else self.seed_to_trial.get(run.seed)
            if trial is not None and trial not in self.finished:
                out[env] = trial
        return out

    def all_spare(self) -> bool:
        """True once every env is running an episode that does not belong to the evaluation."""
        known = all(run.seed is not None for run in self._running.values())
        return bool(self._running) and known and not self.running_trials()

    def update(self, batch: TensorDictBase) -> None:
        """Consume one ``[num_envs, T]`` (or ``[T]``) collector batch."""
        if batch.ndim == 1:
            batch = batch.unsqueeze(0)
        shape = batch.shape[:2]
        seeds = batch.get(EPISODE_SEED).reshape(shape).cpu().numpy()
        done = _flag(batch, (NEXT, "done"), shape)
        truncated = _flag(batch, (NEXT, "truncated"), shape)
        success = _flag(batch, (NEXT, SUCCESS), shape)
        diverged = _flag(batch, (NEXT, *DIVERGED), shape)
        ik = _flag(batch, (NEXT, *IK_CLIPPED), shape)
        dist = batch.get(INITIAL_DISTANCE, None)
        dist = None if dist is None else dist.reshape(shape).float().cpu().numpy()
        for b in range(shape[0]):
            for t in range(shape[1]):
                run = self._running.get(b)
                if run is None or run.seed != int(seeds[b, t]):
                    run = self._running[b] = _Running(seed=int(seeds[b, t]))
                run.length += 1
                run.success |= bool(success[b, t])
                run.diverged |= bool(diverged[b, t])
                run.ik_steps += int(ik[b, t])
                if run.initial_distance is None and dist is not None:
                    run.initial_distance = round(float(dist[b, t]), 4)
                trial = self.seed_to_trial.get(run.seed)
                if trial in self.record_trials:
                    self._keep_frames(run, batch[b, t])
                if done[b, t]:
                    self._finish(run, bool(truncated[b, t]))
                    # The next step of this env starts a new episode, whatever its seed.
                    self._running[b] = _Running(seed=None)

    def _keep_frames(self, run: _Running, step: TensorDictBase) -> None:
        for cam in self.cameras:
            rgb = step.get(rgb_key(cam), None)
            if rgb is not None:
                run.frames.setdefault(cam, []).append(rgb.permute(1, 2, 0).cpu().numpy())
            att = step.get(attention_key(cam), None)
            if att is not None:
                att = att.detach().float().reshape(-1, *att.shape[-2:]).mean(0)
                run.attention.setdefault(cam, []).append(att.cpu().numpy())

    def _finish(self, run: _Running, truncated: bool) -> None:
        trial = self.seed_to_trial.get(run.seed)
        if trial is None or trial in self.finished:
            return
        if run.success:
            reason = None
        elif run.diverged:
            reason = R_DIVERGED
        elif truncated:
            reason = TIMEOUT
        else:
            # The sim never ends an episode because the IK clipped a command (that is counted
            # in ik_clipped_steps); an IK that raises is caught by the rollout as reason "ik".
            reason = TERMINATED
        record = EpisodeRecord(
            trial=trial,
            seed=run.seed,
            success=run.success,
            length=run.length,
            initial_distance=run.initial_distance,
            reason=reason,
            ik_clipped_steps=run.ik_steps,
        )
        self.finished[trial] = record
        trace = None
        if trial in self.record_trials:
            trace = self.traces[trial] = EpisodeTrace(record, run.frames, run.attention)
        if self.on_record is not None:
            self.on_record(record, trace)
