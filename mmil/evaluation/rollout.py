"""Collector-driven evaluation rollouts of one variant, robust to diverging or dying workers.

Each worker env is ``TransformedEnv(base_env, Compose(TrialSeeds(its trials), [test-time
masks,] [occluded cameras,] CenterCrop))`` (the masks: :mod:`mmil.evaluation.input_masks`);
``K`` of them run in a ``SerialEnv`` or a ``ParallelEnv`` (spawn start method, metadata from the
workers, so the parent never creates an EGL context that a child could inherit), and an
``InitTracker`` on top gives the policy its ``is_init`` flag. A ``torchrl.collectors.Collector``
drives the policy (RANDOM exploration: diffusion sampling is the policy) until every trial ended.

If a worker dies, hangs past ``worker_timeout_s`` or raises, the trials then in flight are retried
on fresh workers; a trial in flight at ``max_attempts`` crashes is recorded as a failure (reason
``worker_died``, ``diverged`` for a ``SimulationError``, ``ik`` for an ``IKError``,
``non_finite_observation`` for a NaN or inf observation, else ``env_error``) and the evaluation
goes on.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import (
    CenterCrop,
    Compose,
    EnvBase,
    InitTracker,
    ParallelEnv,
    SerialEnv,
    TransformedEnv,
)
from torchrl.envs.utils import ExplorationType

from mmil.errors import (
    ConfigError,
    IKError,
    MmilError,
    NonFiniteObservationError,
    SimulationError,
    check_choice,
)
from mmil.keys import rgb_key
from mmil.transforms import OccludeCameras

from .episodes import EpisodeTrace, EpisodeTracker
from .input_masks import InputMasking, masking_transforms
from .results import DIVERGED, ENV_ERROR, IK, NON_FINITE, WORKER_DIED, EpisodeRecord
from .trial_seeds import TrialSeeds, trial_seed

log = logging.getLogger(__name__)

BACKENDS: tuple[str, ...] = ("auto", "serial", "parallel")


@dataclass
class RolloutConfig:
    """How to run the episodes of one variant.

    Attributes:
        episodes: trials per variant (the paper: 15).
        num_envs: envs stepped together (workers for ``parallel``).
        backend: ``serial`` (one process), ``parallel`` (one process per env) or ``auto``
            (``parallel`` when ``num_envs > 1``).
        seed: base seed; trial i of variant v starts from ``trial_seed(seed, v, i)``.
        steps_per_batch: collector frames per env per batch.
        videos: record frames of trials ``0 .. videos - 1``.
        worker_timeout_s: a parallel step that takes longer than this counts as a dead worker (a
            serial batch: ``steps_per_batch`` times it; the first reset and step of an outside
            env: once it).
        max_attempts: crashes a trial may be in flight for before it is recorded as failed.
        device: device of the policy.
    """

    episodes: int = 15
    num_envs: int = 1
    backend: str = "auto"
    seed: int = 0
    steps_per_batch: int = 8
    videos: int = 0
    worker_timeout_s: float = 300.0
    max_attempts: int = 2
    device: str = "cpu"

    def __post_init__(self) -> None:
        check_choice("backend", self.backend, BACKENDS)
        for name in ("episodes", "num_envs", "steps_per_batch", "max_attempts"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.videos < 0 or not 0 < self.worker_timeout_s < math.inf:
            raise ConfigError(
                f"videos must be >= 0 and worker_timeout_s a finite number > 0, got "
                f"{self.videos}, {self.worker_timeout_s}"
            )
        if self.seed < 0:
            raise ConfigError(
                f"seed must be >= 0 (it seeds the envs' numpy generators), got {self.seed}"
            )


def worker_env(
    base_fn: Callable[..., EnvBase],
    base_kwargs: dict[str, Any],
    seeds: Sequence[int],
    spare_tag: str,
    crop: tuple[int, int] | None,
    cameras: Sequence[str],
    masking: InputMasking | None = None,
    occluded: Sequence[str] = (),
) -> EnvBase:
    """One worker's env: ``base_fn(**base_kwargs)`` + trial seeds + (``masking``: the test-time
    masks of ``cameras``, on the full frames) + (``occluded``: those cameras' images black,
    :class:`~mmil.transforms.OccludeCameras`) + centre crop to ``(h, w)``.

    A module-level function so that ``ParallelEnv`` can pickle it under the spawn start method.
    """
    base = base_fn(**base_kwargs)
    transforms = [TrialSeeds(seeds, spare_tag)]
    if masking is not None:
        transforms += masking_transforms(masking, base, cameras)
    if occluded:
        transforms.append(OccludeCameras(occluded))
    if crop is not None:
        transforms.append(centre_crop(crop, cameras))
    return TransformedEnv(base, Compose(*transforms))


def centre_crop(crop: tuple[int, int], cameras: Sequence[str]) -> CenterCrop:
    """The evaluation's centre crop of ``cameras`` to ``(h, w)`` (also the policy server's)."""
    # torchrl 0.14's CenterCrop hands [w, h] to torchvision, which reads it as [h, w]: pass
    # the height as ``w`` so that the output really is (h, w) (specs follow the same path).
    return CenterCrop(crop[0], crop[1], in_keys=[rgb_key(c) for c in cameras])


@contextmanager
def time_limit(seconds: float, what: str) -> Iterator[None]:
    """Raise :class:`TimeoutError` naming ``what`` if the block runs longer than ``seconds``.

    Written here because neither TorchRL's ``SerialEnv`` nor a user's env has a step timeout
    (``ParallelEnv`` has its pipe timeout): an env whose ``step`` blocks would hang the
    evaluation. It is ``SIGALRM``, so only the main thread of a Unix process is limited (anywhere
    else the block runs without a limit), and a call stuck inside C code that never returns to
    Python is interrupted only when it does.

    Examples:
        >>> import time
        >>> with time_limit(0.05, "a nap"):
        ...     time.sleep(1)
        Traceback (most recent call last):
        ...
        TimeoutError: a nap took longer than 0.05 s
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(
        signal, "setitimer"
    ):
        yield
        return

    def on_alarm(signum: int, frame: Any) -> None:
        raise TimeoutError(f"{what} took longer than {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _batched_env(cfg: RolloutConfig, worker_kwargs: list[dict[str, Any]]) -> EnvBase:
    n = len(worker_kwargs)
    parallel = cfg.backend == "parallel" or (cfg.backend == "auto" and n > 1)
    if parallel:
        env = ParallelEnv(
            n,
            worker_env,
            create_env_kwargs=worker_kwargs,
            mp_start_method="spawn",
            metadata_from_workers=True,
        )
        # ParallelEnv reads its pipe timeout per instance; a hung worker then raises, not blocks.
        env.BATCHED_PIPE_TIMEOUT = cfg.worker_timeout_s
    else:
        env = SerialEnv(n, worker_env, create_env_kwargs=worker_kwargs)
    return TransformedEnv(env, InitTracker())


class _PolicyFailed(Exception):
    """Carries an exception raised by the policy past the env-failure handling."""


class _GuardedPolicy(TensorDictModuleBase):
    """Re-raises the policy's own errors as :class:`_PolicyFailed`, so that a broken policy
    stops the evaluation instead of being recorded as env failures."""

    def __init__(self, policy: Callable[[TensorDictBase], TensorDictBase]) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(getattr(policy, "in_keys", []))
        self.out_keys = list(getattr(policy, "out_keys", []))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        try:
            return self.policy(tensordict)
        except Exception as exc:
            raise _PolicyFailed() from exc


def _crash_reason(exc: BaseException) -> str:
    # A parallel worker's error reaches this process as a RuntimeError carrying its text.
    if isinstance(exc, NonFiniteObservationError) or NonFiniteObservationError.__name__ in str(exc):
        return NON_FINITE
    if isinstance(exc, SimulationError):
        return DIVERGED
    if isinstance(exc, IKError):
        return IK
    if isinstance(exc, MmilError):
        return ENV_ERROR
    return WORKER_DIED


def run_variant(
    variant: str,
    base_fn: Callable[..., EnvBase],
    base_kwargs: dict[str, Any],
    policy: Callable[[TensorDictBase], TensorDictBase],
    cfg: RolloutConfig,
    *,
    crop: tuple[int, int] | None = None,
    cameras: Sequence[str] = (),
    on_record: Callable[[EpisodeRecord, EpisodeTrace | None], None] | None = None,
    masking: InputMasking | None = None,
    occluded: Sequence[str] = (),
) -> tuple[list[EpisodeRecord], dict[int, EpisodeTrace]]:
    """Run ``cfg.episodes`` trials of ``variant`` and return their records (by trial) and traces.

    Args:
        variant: variant name (enters the trial seeds).
        base_fn: picklable factory of the batch-less base env (e.g. ``mmil.envs.make_env``).
        base_kwargs: its keyword arguments (task, variant, image size...).
        policy: collector policy over a ``[num_envs]`` batch (e.g. a ``ChunkedActor``).
        cfg: rollout settings.
        crop: ``(h, w)`` centre crop of every camera in ``cameras``; ``None`` keeps full frames.
        cameras: cameras to crop and to record for videos.
        on_record: progress callback, called once per finished trial.
        masking: test-time masks of ``cameras`` (None: the images as rendered).
        occluded: cameras whose images the policy gets black (after the masks).

    Returns:
        ``(records sorted by trial, {trial: EpisodeTrace} for the recorded trials)``.
    """
    seed_of = {i: trial_seed(cfg.seed, variant, i) for i in range(cfg.episodes)}
    finished: dict[int, EpisodeRecord] = {}
    traces: dict[int, EpisodeTrace] = {}
    attempts = dict.fromkeys(seed_of, 0)
    # After a crash the batch in flight is lost and so is the knowledge of which trial caused it,
    # so the remaining trials run one per round: a further crash then has exactly one suspect.
    isolated = False
    round_ = 0
    while len(finished) < cfg.episodes:
        pending = [i for i in seed_of if i not in finished]
        queues = [pending[:1]] if isolated else _split(pending, cfg.num_envs)
        tracker = EpisodeTracker(
            {seed_of[i]: i for q in queues for i in q},
            tuple(cameras),
            {i for i in pending if i < cfg.videos},
            on_record=on_record,
        )
        worker_kwargs = [
            {
                "base_fn": base_fn,
                "base_kwargs": base_kwargs,
                "seeds": [seed_of[i] for i in q],
                "spare_tag": f"{variant}/{round_}/{w}",
                "crop": crop,
                "cameras": tuple(cameras),
                "masking": masking,
                "occluded": tuple(occluded),
            }
            for w, q in enumerate(queues)
        ]
        failure: str | None = None
        try:
            _collect(cfg, worker_kwargs, _GuardedPolicy(policy), tracker)
        except _PolicyFailed as exc:
            raise exc.__cause__ from None
        except (RuntimeError, MmilError, EOFError, OSError) as exc:
            log.warning("variant %s: env workers failed: %s", variant, exc)
            failure = _crash_reason(exc)
        suspects = [i for q in queues for i in q if i not in tracker.finished]
        # A crash is attributable only when a single trial was running; else isolate and retry.
        attributable = sum(map(len, queues)) == 1
        if failure is not None and not attributable:
            isolated = True
        elif suspects:
            # Isolated crash, or a clean round that skipped a trial (its seed consumed by an
            # extra reset): retry, but not forever.
            for i in suspects:
                attempts[i] += 1
                if attempts[i] >= cfg.max_attempts:
                    record = EpisodeRecord(i, seed_of[i], False, 0, reason=failure or ENV_ERROR)
                    tracker.finished[i] = record
                    if on_record is not None:
                        on_record(record, None)
        finished.update(tracker.finished)
        traces.update(tracker.traces)
        round_ += 1
    return [finished[i] for i in sorted(finished)], traces


def _split(trials: list[int], num_envs: int) -> list[list[int]]:
    n = min(num_envs, len(trials))
    return [trials[w::n] for w in range(n)]


def _collect(
    cfg: RolloutConfig,
    worker_kwargs: list[dict[str, Any]],
    policy: Callable[[TensorDictBase], TensorDictBase],
    tracker: EpisodeTracker,
) -> None:
    # torchrl's batched envs change the process's torch thread count (ParallelEnv lowers it at
    # start; SerialEnv/ParallelEnv.close() raise it by the worker count), which made every later
    # evaluation in the same process ~10x slower on 2 busy cores: restore it afterwards.
    threads = torch.get_num_threads()
    env = _batched_env(cfg, worker_kwargs)
    collector = None
    try:
        collector = Collector(
            env,
            policy,
            frames_per_batch=cfg.steps_per_batch * len(worker_kwargs),
            total_frames=-1,
            exploration_type=ExplorationType.RANDOM,
            device=cfg.device,
            trust_policy=True,
        )
        batches = iter(collector)
        # In-process envs (serial) have no step timeout of their own: a batch of
        # ``steps_per_batch`` steps gets that many times the worker timeout, and a hung env then
        # fails like a dead worker (retried, then recorded).
        limit = cfg.worker_timeout_s * cfg.steps_per_batch
        while True:
            with time_limit(limit, f"a batch of {cfg.steps_per_batch} env steps"):
                batch = next(batches, None)
            if batch is None:
                break
            tracker.update(batch)
            # Every env is now past its queue (or its trials ended): nothing left to collect.
            if tracker.all_spare() or len(tracker.finished) == len(tracker.seed_to_trial):
                break
    finally:
        if collector is not None:
            collector.shutdown()
        if not env.is_closed:
            env.close()
        torch.set_num_threads(threads)
