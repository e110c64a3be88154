"""Rollout evaluation of a run's EMA policy, at the end of training and optionally periodically.

The rollouts belong to :func:`mmil.evaluation.evaluate`; this module calls it, logs the success
rates and prints the table. At the end of a run it scores ``RUN_DIR/policy.pt``, which
:func:`mmil.trainers.run.finish` has just exported; the periodic hook scores the EMA policy in
memory, so no checkpoint is written for it. Rollouts never run concurrently with training (on 2
cores a chunk took 75x longer in docs/CALIBRATION.md's measurement), so the periodic hook simply
pauses training.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from mmil.config import layout
from mmil.config.train_config import TrainConfig
from mmil.core.devices import resolve_device
from mmil.evaluation.config import EvalConfig
from mmil.evaluation.loading import LoadedCheckpoint, method_label
from mmil.evaluation.report import markdown_report
from mmil.evaluation.results import EvalResult
from mmil.evaluation.scoring import evaluate

_log = logging.getLogger(__name__)


def evaluate_run(
    checkpoint: Path | LoadedCheckpoint,
    cfg: TrainConfig,
    variants: tuple[str, ...] | None = None,
    episodes: int | None = None,
    out: Path | None = None,
) -> EvalResult:
    """Evaluate a run directory's exported policy (or a policy in memory) on ``variants``
    (default: all) with the run's evaluation settings, and print the table.

    Returns:
        The :class:`~mmil.evaluation.results.EvalResult` of :func:`mmil.evaluation.evaluate`.
    """
    config = EvalConfig(
        episodes=episodes if episodes is not None else cfg.eval.episodes,
        seed=cfg.eval.seed,
        device=str(resolve_device(cfg.runtime.device)),
        progress=cfg.runtime.progress,
    )
    result = evaluate(
        checkpoint, variants=list(variants) if variants else None, config=config, out=out
    )
    print(markdown_report([result]))
    return result


def success_rates(result: EvalResult) -> dict[str, float]:
    """``{variant: success rate}`` of an evaluation result."""
    return {str(variant.name): float(variant.rate) for variant in result.variants}


def in_memory_policy(trainer: Any) -> LoadedCheckpoint:
    """The trainer's EMA policy of the current step, as :func:`mmil.evaluation.evaluate` takes
    it (no file: ``weights`` is None)."""
    cfg = trainer.cfg
    return LoadedCheckpoint(
        policy=trainer.ema.module,
        task=cfg.task,
        method=method_label(cfg.method, cfg.augment.kind, trainer.ema.module.config.views),
        image_size=(int(cfg.data.image_size[0]), int(cfg.data.image_size[1])),
        run_dir=Path(trainer.run_dir),
        step=trainer.step,
        aug=cfg.augment.kind,
        detector=cfg.augment.detector,
        tracker=cfg.augment.tracker,
        # As the policy file will note it (mmil.config.resolved), not worked out a second time.
        rollout_tracker=trainer.ema.module.config.extra.get("rollout_tracker", ""),
        env=cfg.data.env,
    )


class PeriodicEvaluation:
    """Trainer hook: every ``every`` steps evaluate the in-memory EMA policy on ``id``.

    The results go to ``RUN_DIR/eval/step_<step>/`` and the success rates into the logs.

    Examples:
        >>> hook = PeriodicEvaluation(every=500)
        >>> hook.every
        500
    """

    def __init__(self, every: int) -> None:
        self.every = every

    def on_step(self, trainer: Any, metrics: dict[str, float]) -> None:
        if trainer.step % self.every or trainer.step == trainer.cfg.optim.steps:
            return
        loaded = in_memory_policy(trainer)
        was_training = loaded.policy.training
        loaded.policy.eval()
        try:
            result = evaluate_run(
                loaded,
                trainer.cfg,
                # An env of the user's own: its default variant (``id`` may not be one of them).
                variants=None if trainer.cfg.data.env else ("id",),
                episodes=trainer.cfg.eval.episodes,
                out=layout.eval_dir(trainer.run_dir, trainer.step),
            )
        finally:
            loaded.policy.train(was_training)
        for variant, rate in success_rates(result).items():
            trainer.logger.log_scalar(f"success/{variant}", rate, step=trainer.step)
        trainer.policy.train()
