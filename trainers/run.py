"""One training run end to end: config -> data -> policy -> trainer -> exported EMA policy -> eval.

:func:`train` is what ``python -m mmil.train`` calls; it reads top to bottom through a handful of
named helpers (``resolve_run``, ``prepare_data``, ``make_policy``, ``make_trainer``,
``finish``). Under ``torchrun`` every rank runs it; rank 0 alone collects, computes masks, writes
files and evaluates, the others wait at barriers.
"""

from __future__ import annotations

import logging
import random
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from mmil.trainers import checkpoint as ckpt
from mmil.trainers.augmentation import prepare_augmentation
from mmil.trainers.config import RESUMABLE_FIELDS, RunConfig, TrainConfig
from mmil.trainers.distributed import (
    DistInfo,
    barrier,
    init_distributed,
    resolve_device,
    shutdown,
)
from mmil.trainers.evaluation import PeriodicEvaluation, evaluate_run
from mmil.trainers.logs import LossPlotHook
from mmil.trainers.pipeline import fit_normalizer, make_train_buffer, open_demos, prepare_demos
from mmil.trainers.trainer import Trainer

from mmil.errors import CheckpointConfigError
from mmil.keys import PROPRIO
from mmil.policies import DiffusionPolicy, save_policy

_log = logging.getLogger(__name__)
POLICY_FILE = "policy.pt"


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

    Raises:
        CheckpointConfigError: ``resume_overrides`` change a field outside RESUMABLE_FIELDS.
    """
    if resume is None:
        return None, cfg
    saved = RunConfig.from_dict(ckpt.read_config(resume))
    bad = {k: v for k, v in resume_overrides.items() if k not in RESUMABLE_FIELDS}
    bad = {k: v for k, v in bad.items() if getattr(saved.train, k) != v}
    if bad or policy_overrides:
        changed = [f"{k}: {getattr(saved.train, k)!r} -> {v!r}" for k, v in bad.items()]
        changed += [f"policy.{k} -> {v!r}" for k, v in policy_overrides.items()]
        raise CheckpointConfigError(
            f"--resume {resume} would continue under another configuration ({'; '.join(changed)}). "
            f"Only these fields may change on resume: {', '.join(RESUMABLE_FIELDS)}"
        )
    train = replace(saved.train, **resume_overrides, run_dir=str(resume))
    return RunConfig(train, saved.policy), train


def train(
    cfg: TrainConfig | None = None,
    *,
    policy_overrides: dict[str, Any] | None = None,
    resume: str | Path | None = None,
    resume_overrides: dict[str, Any] | None = None,
) -> TrainOutcome:
    """Train (or resume) a run; see the module docstring.

    Examples:
        >>> outcome = train(TrainConfig.preset("smoke", run_dir="runs/smoke"))  # doctest: +SKIP
        >>> outcome.policy_path  # doctest: +SKIP
        PosixPath('runs/smoke/policy.pt')
    """
    policy_overrides = dict(policy_overrides or {})
    resume = Path(resume) if resume is not None else None
    run, cfg = resolve_run(cfg, policy_overrides, resume, dict(resume_overrides or {}))
    info = init_distributed(resolve_device(cfg.device, DistInfo()))
    device = resolve_device(cfg.device, info)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    try:
        return _train(cfg, run, policy_overrides, resume, info, device)
    finally:
        shutdown(info)


def _train(
    cfg: TrainConfig,
    run: RunConfig | None,
    policy_overrides: dict[str, Any],
    resume: Path | None,
    info: DistInfo,
    device: torch.device,
) -> TrainOutcome:
    seed_everything(cfg.seed + info.rank)
    dataset, num_steps, (sources, extra_keys, transforms) = prepare_data(cfg, info)
    if run is None:
        proprio_dim = int(dataset.buffer.storage.get(slice(0, 1)).get(PROPRIO).shape[-1])
        run = RunConfig.resolve(cfg, proprio_dim, policy_overrides)
    run_dir = Path(resume) if resume is not None else _shared_run_dir(cfg, info)
    policy = make_policy(run, dataset, num_steps, device)
    buffer = make_train_buffer(
        dataset,
        num_steps,
        run,
        seed=cfg.seed + 1000 * info.rank,
        transforms=transforms,
        extra_obs_keys=extra_keys,
        sources=sources,
    )
    hooks: list[Any] = [LossPlotHook()]
    if cfg.eval_every:
        hooks.append(PeriodicEvaluation(cfg.eval_every))
    trainer = Trainer(run, policy, buffer, run_dir, device, info, hooks)
    if resume is not None:
        state = ckpt.load_latest(run_dir, run.to_dict())
        if state is not None:
            trainer.load_state_dict(state)
            _log.info("resumed %s at step %d", run_dir, trainer.step)
    if info.is_main:
        ckpt.write_config(run_dir, run.to_dict())
    trainer.train()
    return finish(trainer, run_dir, info)


def prepare_data(cfg: TrainConfig, info: DistInfo):
    """Rank 0 collects / masks / augments (cached on disk); then every rank opens the result.

    Returns:
        ``(dataset, steps used, (aligned step tables, their keys, sample-time transforms))``.
    """
    if info.is_main:
        directory = prepare_demos(cfg)
        prepare_augmentation(directory, cfg, build=True)
    barrier(info)
    directory = cfg.resolved_dataset_dir()
    dataset, num_steps = open_demos(directory, cfg)
    augmentation = prepare_augmentation(directory, cfg, build=False, seed=cfg.seed + info.rank)
    return dataset, num_steps, augmentation


def make_policy(
    run: RunConfig, dataset: Any, num_steps: int, device: torch.device
) -> DiffusionPolicy:
    """A fresh policy whose normalizer is fitted on the training steps, on ``device``."""
    return DiffusionPolicy(run.policy, fit_normalizer(dataset, num_steps)).to(device)


def _shared_run_dir(cfg: TrainConfig, info: DistInfo) -> Path:
    """Rank 0 picks the (date-stamped) run directory; the others read it from rank 0."""
    chosen = [str(cfg.resolved_run_dir())]
    if info.enabled:
        torch.distributed.broadcast_object_list(chosen, src=0)
    run_dir = Path(chosen[0])
    if info.is_main:
        if ckpt.list_checkpoints(run_dir):
            raise CheckpointConfigError(
                f"run directory {str(run_dir)!r} already holds checkpoints; continue it with "
                f"--resume {run_dir} or choose another --run-dir"
            )
        run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def finish(trainer: Trainer, run_dir: Path, info: DistInfo) -> TrainOutcome:
    """Export the EMA policy, evaluate it on every variant (rank 0) and print the table."""
    outcome = TrainOutcome(run_dir, None, trainer.step, trainer.history)
    barrier(info)
    if not info.is_main:
        return outcome
    outcome.policy_path = save_policy(run_dir / POLICY_FILE, trainer.ema.module)
    _log.info("saved the EMA policy to %s", outcome.policy_path)
    if trainer.cfg.final_eval:
        outcome.evaluation = evaluate_run(
            run_dir, trainer.cfg, variants=trainer.cfg.eval_variants or None
        )
    return outcome
