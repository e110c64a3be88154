"""The paper's experiments as commands: train (reusing finished runs), evaluate, compare.

Usage::

    python -m mmil.experiment overall    --task pick_bottle_from_shelf [--preset cpu] [--seeds 0,1,2]
    python -m mmil.experiment viewpoints --task place_banana_on_plate
    python -m mmil.experiment regions    --task pick_bottle_from_shelf [--episodes 15] [--dry-run]

Rows per experiment (the paper's tables):

- ``overall``: original, vib_h+aug, vib_f+aug, vib_hf+aug, am+aug;
- ``viewpoints``: am+aug seeing in_hand (o_h, o_p), head (o_f, o_p) or both;
- ``regions``: am only, aug only (original + fractal PixMix), am+aug.

Each (row, training seed) is one training run in ``--runs-dir``, named after a hash of its
resolved training config: the same config always maps to the same directory, and a run whose
final checkpoint exists is not trained again. Every run is evaluated with the same
``--eval-seed``, so trial i starts from the same state for every row and seed (paired). The
output folder gets ``<experiment>_<task>.md`` (ours: mean +- spread over seeds, beside the
paper's numbers) and ``<experiment>_<task>.json`` (every run's results).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mmil.atomic import atomic_write_text, ensure_writable_dir
from mmil.errors import ConfigError, check_choice, run_cli
from mmil.evaluation.paper import (
    PAPER_DISTANCE_STRATA,
    PAPER_RESULTS,
    PLACE,
    ROW_TITLES,
    VARIANT_TITLES,
)
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.evaluation.stats import mean_and_spread
from mmil.keys import CAMERAS, HEAD, IN_HAND

log = logging.getLogger(__name__)

EXPERIMENTS: tuple[str, ...] = ("overall", "viewpoints", "regions")

# Training fields that do not change what is learned; they stay out of the run's identity.
_NOT_IDENTITY = (
    "run_dir",
    "progress",
    "final_eval",
    "eval_every",
    "eval_episodes",
    "eval_variants",
    "logger",
    "num_workers",
    "num_threads",
    "device",
)


@dataclass(frozen=True)
class Row:
    """One row of an experiment table: a label and the training fields that make it."""

    label: str
    method: str
    aug: str
    views: tuple[str, ...] = CAMERAS


ROWS: dict[str, tuple[Row, ...]] = {
    "overall": (
        Row("original", "original", "none"),
        Row("vib_h+aug", "vib_h", "fractal"),
        Row("vib_f+aug", "vib_f", "fractal"),
        Row("vib_hf+aug", "vib_hf", "fractal"),
        Row("am+aug", "am", "fractal"),
    ),
    "viewpoints": (
        Row("in_hand", "am", "fractal", (IN_HAND,)),
        Row("head", "am", "fractal", (HEAD,)),
        Row("both", "am", "fractal", CAMERAS),
    ),
    "regions": (
        Row("am", "am", "none"),
        Row("aug", "original", "fractal"),
        Row("am+aug", "am", "fractal"),
    ),
}


class TrainFn(Protocol):
    """Trains one run from a ``TrainConfig`` (whose ``run_dir`` is set) and returns its dir."""

    def __call__(self, config: Any) -> Path: ...


class EvalFn(Protocol):
    """Evaluates a run directory (same signature subset as :func:`mmil.eval.evaluate`)."""

    def __call__(self, checkpoint: Path, **kwargs: Any) -> EvalResult: ...


def default_train(config: Any) -> Path:
    """Train with the trainer's Python entry point, ``mmil.trainers.run.train``; a run directory
    that already holds checkpoints (a run stopped by a signal or a crash) is resumed."""
    from mmil.trainers.checkpoint import list_checkpoints
    from mmil.trainers.config import RESUMABLE_FIELDS
    from mmil.trainers.run import train

    run_dir = Path(config.run_dir)
    if list_checkpoints(run_dir):
        overrides = {k: getattr(config, k) for k in RESUMABLE_FIELDS if k != "run_dir"}
        return Path(train(resume=run_dir, resume_overrides=overrides).run_dir)
    return Path(train(config).run_dir)


def run_identity(config: Any) -> str:
    """Short hash of the training config fields that decide what is learned."""
    fields = {k: v for k, v in config.to_dict().items() if k not in _NOT_IDENTITY}
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:10]


def is_finished(run_dir: Path, steps: int) -> bool:
    """True if ``run_dir`` holds the checkpoint of its final step ``steps`` (the trainer always
    writes one when a run completes; an interrupted run lacks it and is resumed by training)."""
    from mmil.trainers.checkpoint import CHECKPOINT_DIR, checkpoint_name

    return (run_dir / CHECKPOINT_DIR / checkpoint_name(steps)).is_file()


def plan_runs(
    experiment: str,
    task: str,
    preset: str,
    seeds: Sequence[int],
    runs_dir: Path,
    overrides: dict[str, Any],
) -> list[tuple[Row, int, Any]]:
    """Every (row, seed, TrainConfig with its run_dir) of ``experiment``."""
    from mmil.trainers.config import TrainConfig

    check_choice("experiment", experiment, EXPERIMENTS)
    plan = []
    for row in ROWS[experiment]:
        for seed in seeds:
            fields = {
                **overrides,
                "task": task,
                "method": row.method,
                "aug": row.aug,
                "views": row.views,
                "seed": seed,
            }
            cfg = TrainConfig.preset(preset, **fields)
            name = f"{task}-{row.label.replace('+', '_')}-s{seed}-{run_identity(cfg)}"
            cfg = TrainConfig.preset(
                preset, **fields, run_dir=str(runs_dir / name), final_eval=False
            )
            plan.append((row, seed, cfg))
    return plan


def run_experiment(
    experiment: str,
    task: str,
    *,
    preset: str = "cpu",
    seeds: Sequence[int] = (0,),
    episodes: int = 15,
    variants: Sequence[str] | None = None,
    eval_seed: int = 0,
    num_envs: int = 1,
    runs_dir: Path = Path("runs/experiments"),
    out: Path | None = None,
    overrides: dict[str, Any] | None = None,
    train_fn: TrainFn | None = None,
    eval_fn: EvalFn | None = None,
    dry_run: bool = False,
    max_steps: int | None = None,
) -> dict[str, list[EvalResult]]:
    """Train what is missing, evaluate every run, write the comparison table.

    Returns:
        row label -> one :class:`EvalResult` per training seed (empty lists for a dry run).
    """
    from mmil.eval import evaluate, resolve_variants

    names = resolve_variants(task, variants)
    if not seeds:
        raise ConfigError("seeds must name at least one training seed, e.g. --seeds 0,1,2")
    plan = plan_runs(experiment, task, preset, seeds, Path(runs_dir), dict(overrides or {}))
    if not dry_run:
        # Before hours of training, not when the table is written at the end.
        ensure_writable_dir(runs_dir, "--runs-dir")
        ensure_writable_dir(out if out is not None else runs_dir, "--out")
    train_fn = train_fn or default_train
    eval_fn = eval_fn or evaluate
    results: dict[str, list[EvalResult]] = {row.label: [] for row in ROWS[experiment]}
    for row, seed, cfg in plan:
        run_dir = Path(cfg.run_dir)
        done = is_finished(run_dir, cfg.steps)
        log.info("%s seed %d: %s (%s)", row.label, seed, run_dir, "reused" if done else "to train")
        if dry_run:
            print(f"{row.label:12s} seed {seed}: {run_dir} [{'finished' if done else 'train'}]")
            continue
        if not done:
            run_dir = Path(train_fn(cfg))
        res = eval_fn(
            run_dir,
            variants=names,
            episodes=episodes,
            num_envs=num_envs,
            seed=eval_seed,
            out=run_dir / "eval",
            env_kwargs=None if max_steps is None else {"max_steps": max_steps},
        )
        res.method = row.label
        results[row.label].append(res)
    if not dry_run:
        out = Path(out) if out is not None else Path(runs_dir)
        write_comparison(experiment, task, names, results, out)
    return results


def _rate_cell(rates: list[float]) -> str:
    if not rates:
        return "-"
    mean, spread = mean_and_spread([100 * r for r in rates])
    return f"{mean:.1f}" if len(rates) == 1 else f"{mean:.1f} ± {spread:.1f}"


def comparison_table(
    experiment: str, task: str, variants: Sequence[str], results: dict[str, list[EvalResult]]
) -> str:
    """Markdown: one row per method, per variant our mean ± spread over seeds and the paper's."""
    header = ["method", "seeds"]
    for v in variants:
        header += [f"{VARIANT_TITLES.get(v, v)} (ours)", f"{VARIANT_TITLES.get(v, v)} (paper)"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for label, runs in results.items():
        cells = [ROW_TITLES.get(label, label), str(len(runs))]
        for v in variants:
            rates = [r.variant(v).rate for r in runs]
            paper = PAPER_RESULTS.get(experiment, {}).get(label, {}).get(task, {}).get(v)
            cells += [_rate_cell(rates), "-" if paper is None else f"{paper:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    if task == PLACE:
        text += "\nBy initial robot-plate distance (all variants pooled):\n\n"
        text += "| method | < 0.7 m (ours) | < 0.7 m (paper) | >= 0.7 m (ours) | >= 0.7 m (paper) |\n|---|---|---|---|---|\n"
        for label, runs in results.items():
            near, far = [], []
            for r in runs:
                pooled = VariantResult("all", [e for v in r.variants for e in v.records])
                n, f = pooled.stratified()
                near += [n.rate] if n.episodes else []
                far += [f.rate] if f.episodes else []
            paper = PAPER_DISTANCE_STRATA.get(label) if experiment == "viewpoints" else None
            pn, pf = ("-", "-") if paper is None else (f"{paper[0]:.1f}", f"{paper[1]:.1f}")
            text += f"| {ROW_TITLES.get(label, label)} | {_rate_cell(near)} | {pn} | {_rate_cell(far)} | {pf} |\n"
    return text


def write_comparison(
    experiment: str,
    task: str,
    variants: Sequence[str],
    results: dict[str, list[EvalResult]],
    out: Path,
) -> Path:
    """Write ``<experiment>_<task>.md`` and ``.json`` into ``out``; returns the Markdown path."""
    out.mkdir(parents=True, exist_ok=True)
    md = out / f"{experiment}_{task}.md"
    title = f"# {experiment}: {task}\n\nSuccess rate % (mean ± sample std over training seeds; paper: 15 trials, one seed)\n\n"
    atomic_write_text(md, title + comparison_table(experiment, task, variants, results))
    payload = {label: [r.to_dict() for r in runs] for label, runs in results.items()}
    atomic_write_text(out / f"{experiment}_{task}.json", json.dumps(payload, indent=2))
    return md


def _parse_seeds(text: str) -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise ConfigError(
            f"--seeds expects comma-separated integers such as 0,1,2, got {text!r}"
        ) from exc


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--set expects FIELD=VALUE, got {item!r}")
        try:
            out[key.replace("-", "_")] = json.loads(value)
        except json.JSONDecodeError:
            out[key.replace("-", "_")] = value
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.experiment",
        description="Run one of the paper's experiments: train (reusing finished runs), evaluate with identical trial seeds, compare with the paper.",
    )
    parser.add_argument("experiment", choices=EXPERIMENTS)
    parser.add_argument(
        "--task", required=True, help="pick_bottle_from_shelf or place_banana_on_plate"
    )
    parser.add_argument("--preset", default="cpu", help="training preset (smoke, cpu, paper)")
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds (default 0)")
    parser.add_argument(
        "--steps", type=int, default=None, help="override the preset's gradient steps"
    )
    parser.add_argument("--device", default=None, help="training device (default: the preset's)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any other TrainConfig field, e.g. --set n_demos=30",
    )
    parser.add_argument("--episodes", type=int, default=15, help="evaluation trials per variant")
    parser.add_argument("--variants", default="", help="comma-separated variants (default: all)")
    parser.add_argument(
        "--eval-seed",
        type=int,
        default=0,
        help="seed of the evaluation trials (same for every run)",
    )
    parser.add_argument(
        "--num-envs", type=int, default=1, help="envs stepped together in evaluation"
    )
    parser.add_argument(
        "--max-steps", type=int, default=None, help="evaluation step limit (default: the task's)"
    )
    parser.add_argument(
        "--runs-dir", default="runs/experiments", help="where runs live (and are reused)"
    )
    parser.add_argument(
        "--out", default=None, help="folder of the comparison table (default: --runs-dir)"
    )
    parser.add_argument(
        "--dry-run", action="store_true", help="list the runs and whether they are finished"
    )
    return parser


def main(argv: Sequence[str] | None = None, train_fn: Callable[[Any], Path] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    def body() -> int:
        overrides = _parse_set(args.set)
        if args.steps is not None:
            overrides["steps"] = args.steps
        if args.device is not None:
            overrides["device"] = args.device
        seeds = _parse_seeds(args.seeds)
        variants = [v for v in args.variants.split(",") if v]
        results = run_experiment(
            args.experiment,
            args.task,
            preset=args.preset,
            seeds=seeds,
            episodes=args.episodes,
            variants=variants or None,
            eval_seed=args.eval_seed,
            num_envs=args.num_envs,
            runs_dir=Path(args.runs_dir),
            out=Path(args.out) if args.out else None,
            overrides=overrides,
            train_fn=train_fn,
            dry_run=args.dry_run,
            max_steps=args.max_steps,
        )
        if not args.dry_run:
            from mmil.eval import resolve_variants

            names = resolve_variants(args.task, variants or None)
            print(comparison_table(args.experiment, args.task, names, results))
        return 0

    return run_cli(body, "finished runs are kept; rerun the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
