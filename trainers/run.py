"""One training run end to end: config -> data -> policy -> trainer -> exported EMA policy -> eval.

:func:`train` is what ``python -m mmil.train`` calls; it reads top to bottom through a handful of
named helpers (``resolve_run``, ``claim_run_dir``, ``prepare_data``, ``make_policy``,
``finish``). Under ``torchrun`` every rank runs it; rank 0 alone collects, computes masks, writes
files and evaluates, the others wait at barriers.

A run directory has one writer: rank 0 holds ``RUN_DIR/.lock`` (:class:`mmil.core.locks.DirectoryLock`)
from before the data work until the final evaluation, so a second training or a ``--resume``
into it while it runs is refused at once. ``config.json`` stores the dataset and run folders as
absolute paths, so ``--resume RUN_DIR`` and ``python -m mmil.eval`` work from any working
directory; a resume never collects demonstrations.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmil.config import layout
from mmil.config.identity import RESUMABLE_FIELDS
from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.core.atomic import ensure_writable_dir
from mmil.core.devices import resolve_device
from mmil.core.locks import DirectoryLock
from mmil.data.meta import dataset_identity
from mmil.errors import CheckpointConfigError, TrainingInterrupted
from mmil.evaluation import simulator_mismatch
from mmil.policies import DiffusionPolicy, save_policy
from mmil.policies.config import PolicyConfig, vib_cameras
from mmil.trainers import training_state as ckpt
from mmil.trainers.bottleneck import BottleneckWatch
from mmil.trainers.distributed import DistInfo, barrier, init_distributed, shutdown
from mmil.trainers.evaluation import PeriodicEvaluation, evaluate_run
from mmil.trainers.logs import LossPlotHook, truncate_logs
from mmil.trainers.pipeline import (
    TrainingData,
    fit_normalizer,
    make_run_config,
    make_train_buffer,
    open_training_data,
    prepare_demos,
)
from mmil.trainers.timing import PhaseClock, describe_session, record_session
from mmil.trainers.trainer import Trainer

_log = logging.getLogger(__name__)


@dataclass
class TrainOutcome:
    """What a finished run produced (on rank 0; other ranks get empty paths).

    Attributes:
        run_dir: the run directory.
        policy_path: the exported EMA policy (``RUN_DIR/policy.pt``, :func:`mmil.policies.load_policy`).
        steps: gradient steps done.
        history: logged metrics (one dict per log step of this process's session).
        evaluation: the evaluation result object, or None when skipped.
    """

    run_dir: Path
    policy_path: Path | None
    steps: int
    history: list[dict[str, float]] = field(default_factory=list)
    evaluation: Any = None


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def resolve_run(
    cfg: TrainConfig | None,
    policy_overrides: dict[str, Any],
    resume: Path | None,
    resume_overrides: dict[str, Any],
) -> tuple[RunConfig | None, TrainConfig]:
    """The training config of a new run, or the saved one of ``resume`` with allowed overrides.

    On resume, ``dataset_dir`` may be given when it names the saved folder (``config.json``
    may store it relative, as runs written before absolute paths do).

    Raises:
        CheckpointError: ``RUN_DIR/config.json`` is missing, malformed or ill-typed.
        CheckpointConfigError: ``resume_overrides`` change a field outside RESUMABLE_FIELDS.
    """
    if resume is None:
        return None, cfg
    saved = layout.read_run_config(resume)
    overrides = dict(resume_overrides)
    if "dataset_dir" in overrides and _same_folder(
        overrides["dataset_dir"], saved.train.resolved_dataset_dir()
    ):
        del overrides["dataset_dir"]
    bad = {k: v for k, v in overrides.items() if k not in RESUMABLE_FIELDS}
    bad = {k: v for k, v in bad.items() if getattr(saved.train, k) != v}
    if bad or policy_overrides:
        changed = [f"{k}: {getattr(saved.train, k)!r} -> {v!r}" for k, v in bad.items()]
        changed += [f"policy.{k} -> {v!r}" for k, v in policy_overrides.items()]
        raise CheckpointConfigError(
            f"--resume {resume} would continue under another configuration ({'; '.join(changed)}). "
            f"Only these fields may change on resume: {', '.join(RESUMABLE_FIELDS)}"
        )
    overrides = {k: v for k, v in overrides.items() if k in RESUMABLE_FIELDS}
    train = saved.train.replace(**overrides, run_dir=str(Path(resume).resolve()))
    return RunConfig(train), train


def _same_folder(a: str | Path, b: str | Path) -> bool:
    return Path(a).resolve() == Path(b).resolve()


def training_hooks(policy: PolicyConfig, eval_every: int) -> list[Any]:
    """The trainer's hooks: the loss plot, a bottleneck-collapse warning for the VIB methods,
    and a periodic evaluation every ``eval_every`` steps (0: none)."""
    hooks: list[Any] = [LossPlotHook()]
    bottlenecked = vib_cameras(policy.method)
    if bottlenecked:
        hooks.append(BottleneckWatch(bottlenecked, policy.vib_beta))
    if eval_every:
        hooks.append(PeriodicEvaluation(eval_every))
    return hooks


def train(
    cfg: TrainConfig | None = None,
    *,
    policy_overrides: dict[str, Any] | None = None,
    resume: str | Path | None = None,
    resume_overrides: dict[str, Any] | None = None,
    resume_on_changed_data: bool = False,
) -> TrainOutcome:
    """Train (or resume) a run; see the module docstring.

    A run records the identity of its demonstrations (``RUN_DIR/dataset.json``); a resume whose
    dataset has changed since (episodes dropped by a repair, added by a collection) is refused,
    unless ``resume_on_changed_data`` (then the new identity is recorded).

    Raises:
        CheckpointConfigError: a resume on a dataset that changed, naming what changed.
        LockedError: another process is writing the run directory.
        TrainingInterrupted: SIGTERM or SIGINT stopped training (a checkpoint of the current
            step was written first).

    Examples:
        >>> outcome = train(TrainConfig.preset("smoke", run_dir="runs/smoke"))  # doctest: +SKIP
        >>> outcome.policy_path  # doctest: +SKIP
        PosixPath('runs/smoke/policy.pt')
    """
    policy_overrides = dict(policy_overrides or {})
    resume = Path(resume) if resume is not None else None
    run, cfg = resolve_run(cfg, policy_overrides, resume, dict(resume_overrides or {}))
    info = init_distributed(resolve_device(cfg.runtime.device))
    device = resolve_device(cfg.runtime.device, info.local_rank)
    if cfg.runtime.num_threads:
        torch.set_num_threads(cfg.runtime.num_threads)
    try:
        run_dir, lock = claim_run_dir(cfg, resume, info)
        try:
            return _train(cfg, run, policy_overrides, run_dir, resume is not None, info, device,
                          resume_on_changed_data)  # fmt: skip
        finally:
            if lock is not None:
                lock.release()
    finally:
        shutdown(info)


def _train(
    cfg: TrainConfig,
    run: RunConfig | None,
    policy_overrides: dict[str, Any],
    run_dir: Path,
    resuming: bool,
    info: DistInfo,
    device: torch.device,
    resume_on_changed_data: bool = False,
) -> TrainOutcome:
    seed_everything(cfg.seed + info.rank)
    clock = PhaseClock()
    with clock.phase("data"):
        data = prepare_data(cfg, info, collect=not resuming)
    dataset, num_steps, augmentation = data.demos, data.num_steps, data.augmentation
    check_dataset(run_dir, dataset, resuming, resume_on_changed_data, write=info.is_main)
    if run is None:
        # Absolute folders: --resume and mmil.eval then work from any working directory.
        cfg = data.train.replace(
            dataset_dir=str(cfg.resolved_dataset_dir().resolve()), run_dir=str(run_dir)
        )
        run = make_run_config(cfg, dataset, policy_overrides)
    in_simulator = _can_evaluate_in_simulator(run, info)
    policy = make_policy(run, dataset, num_steps, device)
    buffer = make_train_buffer(
        dataset,
        num_steps,
        run,
        seed=cfg.seed + 1000 * info.rank,
        transforms=augmentation.transforms,
        extra_obs_keys=augmentation.extra_obs_keys,
        sources=augmentation.sources,
    )
    hooks = training_hooks(policy.config, cfg.eval.every if in_simulator else 0)
    trainer = Trainer(run, policy, buffer, run_dir, device, info, hooks)
    if resuming:
        state = ckpt.load_latest_checkpoint(run_dir, run.to_dict())
        if state is not None:
            trainer.load_state_dict(state)
            _log.info("resumed %s at step %d", run_dir, trainer.step)
        if info.is_main:
            # Rows logged after that checkpoint are logged again by the steps that redo them.
            truncate_logs(run_dir, trainer.step)
    if info.is_main:
        layout.write_config(run_dir, run.to_dict())
    first_step, status = trainer.step, "failed"
    try:
        with clock.phase("training"):
            trainer.train()
        outcome = finish(trainer, run_dir, info, evaluate=in_simulator, clock=clock)
        status = "finished"
        return outcome
    except TrainingInterrupted:
        status = "interrupted"
        raise
    finally:
        if info.is_main:
            session = clock.session(
                steps=(first_step, trainer.step), resumed=resuming, status=status
            )
            try:
                path = record_session(run_dir, session)
                _log.info("wall time: %s (%s)", describe_session(session), path)
            except Exception as exc:  # an auxiliary record must not fail or mask the run's end
                _log.warning("could not record the wall time in %s: %s", run_dir, exc)


def check_dataset(
    run_dir: Path, dataset: Any, resuming: bool, accept_changed: bool, *, write: bool = True
) -> None:
    """Record the identity of the run's demonstrations, or on resume check it is the recorded
    one (a run written before mmil recorded it takes the one it finds).

    Raises:
        CheckpointConfigError: on resume, the dataset changed and ``accept_changed`` is False.
    """
    current = dataset_identity(dataset.meta)
    recorded = layout.read_dataset_identity(run_dir) if resuming else None
    if recorded is not None and recorded != current:
        changed = "; ".join(
            f"{key}: {recorded.get(key)!r} -> {current[key]!r}"
            for key in current
            if recorded.get(key) != current[key]
        )
        if not accept_changed:
            raise CheckpointConfigError(
                f"--resume {run_dir}: its dataset {str(dataset.directory)!r} changed since the "
                f"run started ({changed}); resume on the demonstrations it started with, or pass "
                "--resume-on-changed-data to continue on these"
            )
        _log.warning("resuming %s on a changed dataset (%s), as asked", run_dir, changed)
    if write and recorded != current:
        layout.write_dataset_identity(run_dir, current)


def _can_evaluate_in_simulator(run: RunConfig, info: DistInfo) -> bool:
    """Whether the simulator (the built-in one, or the run's ``env``) can roll the policy out;
    if not, rank 0 logs why it is skipped."""
    if run.train.data.env:
        return True  # its factory's env; evaluate() checks it fits the policy before a rollout
    reason = simulator_mismatch(run.train.task, run.policy.views, run.policy.action_dim)
    if reason is not None and info.is_main:
        _log.info(
            "collection and evaluation in the simulator are skipped: %s. Training uses the "
            "demonstrations in %s as they are and exports %s for your robot",
            reason, run.train.data.dataset_dir, Path(run.train.runtime.run_dir) / layout.POLICY_FILE,
        )  # fmt: skip
    return reason is None


def prepare_data(cfg: TrainConfig, info: DistInfo, *, collect: bool = True) -> TrainingData:
    """Rank 0 collects / masks / augments (cached on disk) and keeps what it opened; then every
    other rank opens the result. Each process loads the demos once.

    Args:
        cfg: the training config.
        info: this process's rank.
        collect: collect the default dataset when it is missing (never on resume: a resumed
            run trains on the demonstrations it started with).

    Returns:
        The demos, the steps used and the augmentation (:class:`TrainingData`).
    """
    data = None
    if info.is_main:
        # The transforms are seeded with their own generators, so rank 0 keeps those it built.
        directory = prepare_demos(cfg, collect=collect)
        data = open_training_data(directory, cfg, build=True, seed=cfg.seed + info.rank)
    barrier(info)
    if data is None:
        directory = cfg.resolved_dataset_dir()
        data = open_training_data(directory, cfg, build=False, seed=cfg.seed + info.rank)
    return data


def make_policy(
    run: RunConfig, dataset: Any, num_steps: int, device: torch.device
) -> DiffusionPolicy:
    """A fresh policy whose normalizer is fitted on the training steps, on ``device``."""
    return DiffusionPolicy(run.policy, fit_normalizer(dataset, num_steps)).to(device)


def claim_run_dir(
    cfg: TrainConfig, resume: Path | None, info: DistInfo
) -> tuple[Path, DirectoryLock | None]:
    """The absolute run directory (rank 0 picks the date-stamped default and the others read it
    from rank 0), locked by rank 0 for the whole run.

    Raises:
        OutputPathError: a new run's directory cannot be created or written.
        LockedError: another process is writing it.
        CheckpointConfigError: a new run's directory already holds checkpoints.
    """
    chosen = [str(resume if resume is not None else cfg.resolved_run_dir())]
    if info.enabled:
        torch.distributed.broadcast_object_list(chosen, src=0)
    run_dir = Path(chosen[0]).resolve()
    if not info.is_main:
        return run_dir, None
    ensure_writable_dir(run_dir, "--resume" if resume is not None else "--run-dir")
    if cfg.augment.kind != "none":
        from mmil.transforms.masks.selection import check_spec

        check_spec("detector", cfg.augment.detector)
        check_spec("tracker", cfg.augment.tracker)
    from mmil.evaluation.input_masks import check_tracker_choice

    check_tracker_choice(cfg.eval.tracker)  # read by --aug mask runs only, checked for all
    lock = DirectoryLock(
        run_dir,
        "run directory",
        advice="wait for that training to finish (then --resume continues it) or choose "
        "another --run-dir",
    )
    if resume is None and layout.list_checkpoints(run_dir):
        lock.release()
        raise CheckpointConfigError(
            f"run directory {str(run_dir)!r} already holds checkpoints; continue it with "
            f"--resume {run_dir} or choose another --run-dir"
        )
    return run_dir, lock


def finish(
    trainer: Trainer,
    run_dir: Path,
    info: DistInfo,
    *,
    clock: PhaseClock,
    evaluate: bool = True,
) -> TrainOutcome:
    """Export the EMA policy, evaluate it on every variant (rank 0; ``evaluate`` and the config's
    ``final_eval``; timed as ``clock``'s evaluation phase) and print the table."""
    outcome = TrainOutcome(run_dir, None, trainer.step, trainer.history)
    barrier(info)
    if not info.is_main:
        return outcome
    outcome.policy_path = save_policy(
        run_dir / layout.POLICY_FILE, trainer.ema.module, trainer.step
    )
    _log.info("saved the EMA policy to %s", outcome.policy_path)
    if evaluate and trainer.cfg.eval.final:
        with clock.phase("evaluation"):
            outcome.evaluation = evaluate_run(
                run_dir, trainer.cfg, variants=trainer.cfg.eval.variants or None
            )
    return outcome
