"""Rollout evaluation of a run's EMA policy, at the end of training and optionally periodically.

The rollouts themselves belong to :mod:`mmil.eval` (``evaluate(checkpoint_dir, variants=...,
episodes=...)``); this module exports the EMA weights where that function reads them
(``RUN_DIR/policy.pt``), calls it, logs the success rates and prints the table. Rollouts never run
concurrently with training (on 2 cores a chunk took 75x longer in docs/CALIBRATION.md's measurement), so
the periodic hook simply pauses training.
"""

from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Any

from mmil.trainers.config import TrainConfig
from mmil.trainers.distributed import DistInfo, resolve_device

_log = logging.getLogger(__name__)


def _evaluate_function() -> Any | None:
    """``mmil.eval.evaluate`` if that module is installed, else None."""
    try:
        module = importlib.import_module("mmil.eval")
    except ModuleNotFoundError as exc:
        if exc.name != "mmil.eval":
            raise
        return None
    return getattr(module, "evaluate", None)


def evaluate_run(
    run_dir: Path,
    cfg: TrainConfig,
    variants: tuple[str, ...] | None = None,
    episodes: int | None = None,
    out: Path | None = None,
    step: int | None = None,
) -> Any | None:
    """Evaluate ``RUN_DIR``'s exported policy (or its checkpoint of ``step``) on ``variants``
    (default: all) and print the table.

    Returns:
        The evaluation result of :func:`mmil.eval.evaluate`, or None when that is unavailable.
    """
    evaluate = _evaluate_function()
    if evaluate is None:
        _log.warning("evaluation skipped: mmil.eval.evaluate is not available in this install")
        print("evaluation skipped: mmil.eval.evaluate is not available in this install")
        return None
    kwargs: dict[str, Any] = {
        "variants": list(variants) if variants else None,
        "episodes": episodes if episodes is not None else cfg.eval_episodes,
        "seed": cfg.eval_seed,
        "device": str(resolve_device(cfg.device, DistInfo())),
        "progress": cfg.progress,
    }
    if out is not None:
        kwargs["out"] = out
    if step is not None:
        kwargs["step"] = step
    result = evaluate(run_dir, **kwargs)
    table = _table(result)
    if table:
        print(table)
    return result


def _table(result: Any) -> str:
    try:
        from mmil.evaluation.report import markdown_report

        return markdown_report([result])
    except (ImportError, AttributeError, TypeError):
        return str(result)


def success_rates(result: Any) -> dict[str, float]:
    """``{variant: success rate}`` from an evaluation result (empty if it has no variants)."""
    rates = {}
    for variant in getattr(result, "variants", []) or []:
        rates[str(variant.name)] = float(variant.rate)
    return rates


class PeriodicEvaluation:
    """Trainer hook: every ``every`` steps checkpoint and evaluate the EMA policy on ``id``.

    Examples:
        >>> hook = PeriodicEvaluation(every=500)
        >>> hook.every
        500
    """

    def __init__(self, every: int) -> None:
        self.every = every

    def on_step(self, trainer: Any, metrics: dict[str, float]) -> None:
        if trainer.step % self.every or trainer.step == trainer.cfg.steps:
            return
        if (
            trainer.last_checkpoint is None
            or trainer.last_checkpoint.name != f"step_{trainer.step:06d}.pt"
        ):
            trainer.save()  # the checkpoint of this step holds the EMA weights to evaluate
        out = trainer.run_dir / "eval" / f"step_{trainer.step:06d}"
        result = evaluate_run(
            trainer.run_dir,
            trainer.cfg,
            variants=("id",),
            episodes=trainer.cfg.eval_episodes,
            out=out,
            step=trainer.step,
        )
        for variant, rate in success_rates(result).items():
            trainer.logger.log_scalar(f"success/{variant}", rate, step=trainer.step)
        trainer.policy.train()
