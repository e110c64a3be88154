"""The paper's experiments as commands: train (reusing finished runs), evaluate, compare.

Usage::

    python -m mmil.experiment overall    --task pick_bottle_from_shelf [--preset cpu] [--seeds 0,1,2]
    python -m mmil.experiment viewpoints --task place_banana_on_plate
    python -m mmil.experiment regions    --task pick_bottle_from_shelf [--episodes 30] [--dry-run]
    python -m mmil.experiment regions    --task pick_bottle_from_shelf --render

Rows per experiment (the paper's tables):

- ``overall``: original, vib_h+aug, vib_f+aug, vib_hf+aug, am+aug;
- ``viewpoints``: am+aug seeing in_hand (o_h, o_p), head (o_f, o_p) or both;
- ``regions``: am only, aug only (original + fractal PixMix), am+aug.

Each (row, training seed) is one training run in ``--runs-dir``, named after a hash of its
resolved training config: the same config always maps to the same directory, and a run whose
final checkpoint exists is not trained again, also when another row of the same config trained
it (viewpoints' ``both`` is the ``am+aug`` of the other two experiments). Every run is evaluated with the same
``--eval-seed``, so trial i starts from the same state for every row and seed (paired). The
``--out`` folder (default ``results/``) gets ``<experiment>_<task>.json`` (every run's trials,
:mod:`mmil.evaluation.comparison`), ``.md`` (the table beside the paper's numbers, with Wilson
intervals, and the paper's claims judged on paired trials, :mod:`mmil.evaluation.claims`) and
``.png``. A (row, seed) found in the ``.json`` is not trained or evaluated again, so a grid can
be completed over several sittings; ``--render`` redraws the ``.md`` and ``.png`` from the
``.json`` alone.
"""

from __future__ import annotations

import argparse
import glob
import json
import logging
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

from mmil import run_dir as layout
from mmil.atomic import ensure_writable_dir
from mmil.errors import CheckpointError, ConfigError, check_choice, run_cli
from mmil.evaluation.comparison import (
    ExperimentRecords,
    RunRecord,
    comparison_table,
    render,
)
from mmil.evaluation.report import RESULTS_FILE
from mmil.evaluation.results import EvalResult
from mmil.evaluation.scoring import evaluate, resolve_variants
from mmil.flags import add_dataclass_flags, collect_overrides
from mmil.keys import CAMERAS, HEAD, IN_HAND
from mmil.run_config import AUG_FIELDS, TrainConfig
from mmil.run_identity import RESUMABLE_FIELDS, run_identity

log = logging.getLogger(__name__)

EXPERIMENTS: tuple[str, ...] = ("overall", "viewpoints", "regions")
#: Training fields with a flag of their own (the others through ``--set``).
_TRAINING_FLAGS: tuple[str, ...] = ("steps", "device")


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
    """Evaluates a run directory (same signature subset as :func:`mmil.evaluation.evaluate`)."""

    def __call__(self, checkpoint: Path, **kwargs: Any) -> EvalResult: ...


def default_train(config: Any) -> Path:
    """Train with the trainer's Python entry point, ``mmil.trainers.run.train``; a run directory
    that already holds checkpoints (a run stopped by a signal or a crash) is resumed."""
    from mmil.trainers.run import train

    run_dir = Path(config.run_dir)
    if layout.list_checkpoints(run_dir):
        overrides = {k: getattr(config, k) for k in RESUMABLE_FIELDS if k != "run_dir"}
        return Path(train(resume=run_dir, resume_overrides=overrides).run_dir)
    return Path(train(config).run_dir)


def is_finished(run_dir: Path, steps: int) -> bool:
    """True if ``run_dir`` holds the checkpoint of its final step ``steps`` (the trainer always
    writes one when a run completes; an interrupted run lacks it and is resumed by training)."""
    return layout.checkpoint_path(run_dir, steps).is_file()


def _finished_twin(runs_dir: Path, task: str, seed: int, identity: str, steps: int) -> Path | None:
    """A finished run of the same identity under another row's name, e.g. viewpoints' ``both``
    is the ``am+aug`` row of ``overall`` and ``regions``: one training serves all three."""
    twins = sorted(Path(runs_dir).glob(f"{glob.escape(task)}-*-s{seed}-{identity}"))
    return next((twin for twin in twins if is_finished(twin, steps)), None)


def plan_runs(
    experiment: str,
    task: str,
    preset: str,
    seeds: Sequence[int],
    runs_dir: Path,
    overrides: dict[str, Any],
) -> list[tuple[Row, int, Any]]:
    """Every (row, seed, TrainConfig with its run_dir) of ``experiment``. Overrides of the
    augmentation (:data:`~mmil.run_config.AUG_FIELDS`, e.g. ``--set aug_colour_p=0.5``) apply to
    the rows with augmentation only: a row without it learns the same whatever they are, so it
    keeps its run (and its records)."""
    check_choice("experiment", experiment, EXPERIMENTS)
    plan = []
    for row in ROWS[experiment]:
        own = overrides
        if row.aug == "none":
            own = {k: v for k, v in overrides.items() if k not in AUG_FIELDS}
            if own != overrides:
                log.info(
                    "%s: no augmentation, so %s do not apply",
                    row.label,
                    sorted(overrides.keys() - own.keys()),
                )
        for seed in seeds:
            fields = {
                **own,
                "task": task,
                "method": row.method,
                "aug": row.aug,
                "views": row.views,
                "seed": seed,
            }
            cfg = TrainConfig.preset(preset, **fields)
            identity = run_identity(cfg)
            name = f"{task}-{row.label.replace('+', '_')}-s{seed}-{identity}"
            run_dir = _finished_twin(runs_dir, task, seed, identity, cfg.steps) or runs_dir / name
            cfg = TrainConfig.preset(preset, **fields, run_dir=str(run_dir), final_eval=False)
            plan.append((row, seed, cfg))
    return plan


def run_experiment(
    experiment: str,
    task: str,
    *,
    preset: str = "cpu",
    seeds: Sequence[int] = (0,),
    episodes: int = 30,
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
    rows: Sequence[str] | None = None,
    curve_steps: Sequence[int] = (),
) -> dict[str, dict[int, EvalResult]]:
    """Train what is missing, evaluate what has no record yet, write the records and the table.

    A (row, seed) whose record with this protocol (``episodes``, ``eval_seed``) is in
    ``out/<experiment>_<task>.json`` is neither trained nor evaluated again, even when its run
    directory is gone; a finished run directory is evaluated without training; a run's own
    ``eval/results.json`` with this protocol (the trainer's final evaluation) is reused. The
    records, the Markdown table and the chart are rewritten after every run, so an interrupted
    grid keeps what it measured. ``rows`` (labels) limits what is trained and evaluated now; the
    table still shows every row that has records. ``curve_steps`` also scores each run's
    checkpoints of those steps on the same trials (the step curve); the runs then keep all their
    checkpoints (``keep_checkpoints`` does not change what is learned, so not the run's name).

    Returns:
        row label -> training seed -> :class:`EvalResult` (empty for a dry run).
    """
    names = resolve_variants(task, variants)
    if not seeds:
        raise ConfigError("seeds must name at least one training seed, e.g. --seeds 0,1,2")
    plan = plan_runs(experiment, task, preset, seeds, Path(runs_dir), dict(overrides or {}))
    for label in rows or ():
        check_choice("row", label, [row.label for row in ROWS[experiment]])
    if curve_steps:
        plan = [(row, seed, _keeping_curve(cfg, curve_steps)) for row, seed, cfg in plan]
    out = Path(out) if out is not None else Path(runs_dir)
    if not dry_run:
        # Before hours of training, not when the table is written at the end.
        ensure_writable_dir(runs_dir, "--runs-dir")
        ensure_writable_dir(out, "--out")
    records_path = ExperimentRecords.path(out, experiment, task)
    records = (
        ExperimentRecords.load(records_path)
        if records_path.is_file()
        else ExperimentRecords(experiment, task)
    )
    records.variants = list(names)
    records.plan = [(row.label, seed, run_identity(cfg)) for row, seed, cfg in plan]
    train_fn = train_fn or default_train
    eval_fn = eval_fn or evaluate
    for row, seed, cfg in plan:
        run_dir = Path(cfg.run_dir)
        key = (row.label, seed, run_identity(cfg), episodes, eval_seed, None)
        record = records.find(key)
        have = {v.name for v in record.result.variants} if record is not None else set()
        missing = [n for n in names if n not in have]
        done = is_finished(run_dir, cfg.steps)
        state = "measured" if not missing else "finished" if done else "train"
        if rows and row.label not in rows:
            state = "skipped: not in --rows"
            missing = []
        log.info("%s seed %d: %s (%s)", row.label, seed, run_dir, state)
        if dry_run:
            print(f"{row.label:12s} seed {seed}: {run_dir} [{state}]")
            continue
        if not missing:
            continue
        if not done:
            run_dir = Path(train_fn(cfg))
        own = _own_evaluation(run_dir, missing, episodes, eval_seed, cfg.steps, max_steps)
        measured = list(own.variants) if own is not None else []
        todo = [n for n in missing if n not in {v.name for v in measured}]
        if todo:
            res = eval_fn(
                run_dir,
                variants=todo,
                out=layout.eval_dir(run_dir),
                **_protocol(episodes, eval_seed, num_envs, max_steps),
            )
            measured += [v for v in res.variants if v.name in todo]
        else:
            res = own  # every variant measured by the trainer: keep its weights and step
        kept = [v for v in record.result.variants] if record is not None else []
        res.variants = kept + measured
        res.method = row.label
        records.put(RunRecord(row.label, seed, key[2], run_dir.name, episodes, eval_seed, res))
        records.save(records_path)
        render(records, out)
    for row, seed, cfg in [] if dry_run else plan:
        if (rows and row.label not in rows) or not is_finished(Path(cfg.run_dir), cfg.steps):
            continue
        for step in curve_steps:
            _score_step(
                records,
                row.label,
                seed,
                cfg,
                step,
                names,
                episodes,
                eval_seed,
                eval_fn,
                num_envs,
                max_steps,
            )
            records.save(records_path)
            render(records, out)
    results = {} if dry_run else records.planned()
    if not dry_run:
        records.save(records_path)
        render(records, out)
    return results


def _protocol(episodes: int, eval_seed: int, num_envs: int, max_steps: int | None) -> dict:
    """The evaluation arguments every run of an experiment shares (paired trials)."""
    return {
        "episodes": episodes,
        "seed": eval_seed,
        "num_envs": num_envs,
        "env_kwargs": None if max_steps is None else {"max_steps": max_steps},
    }


def _keeping_curve(cfg: Any, curve_steps: Sequence[int]) -> Any:
    """``cfg`` keeping every checkpoint, after checking each curve step is one it writes."""
    for step in curve_steps:
        if not 0 < step < cfg.steps or step % cfg.checkpoint_every:
            raise ConfigError(
                f"curve step {step} is not a checkpoint of the run: valid steps are multiples of "
                f"checkpoint_every={cfg.checkpoint_every} below steps={cfg.steps}"
            )
    keep = max(cfg.keep_checkpoints, cfg.steps // cfg.checkpoint_every + 1)
    return replace(cfg, keep_checkpoints=keep)


def _score_step(
    records: ExperimentRecords,
    label: str,
    seed: int,
    cfg: Any,
    step: int,
    names: Sequence[str],
    episodes: int,
    eval_seed: int,
    eval_fn: EvalFn,
    num_envs: int,
    max_steps: int | None,
) -> None:
    """Add the record of checkpoint ``step`` of one run (the variants it lacks), if that
    checkpoint is still on disk."""
    run_dir = Path(cfg.run_dir)
    key = (label, seed, run_identity(cfg), episodes, eval_seed, step)
    record = records.find(key)
    have = {v.name for v in record.result.variants} if record is not None else set()
    todo = [n for n in names if n not in have]
    if not todo:
        return
    if not layout.checkpoint_path(run_dir, step).is_file():
        log.warning(
            "%s seed %d: no checkpoint of step %d in %s, left out of the curve",
            label,
            seed,
            step,
            run_dir,
        )
        return
    res = eval_fn(
        run_dir,
        variants=todo,
        out=layout.curve_eval_dir(run_dir, step),
        step=step,
        **_protocol(episodes, eval_seed, num_envs, max_steps),
    )
    res.variants = (list(record.result.variants) if record is not None else []) + [
        v for v in res.variants if v.name in todo
    ]
    res.method, res.step = label, step
    records.put(RunRecord(label, seed, key[2], run_dir.name, episodes, eval_seed, res, step))


def _own_evaluation(
    run_dir: Path,
    variants: Sequence[str],
    episodes: int,
    eval_seed: int,
    steps: int,
    max_steps: int | None,
) -> EvalResult | None:
    """``run_dir/eval/results.json`` (the trainer's final evaluation writes it) reduced to the
    ``variants`` measured with this protocol on the final weights, else None."""
    path = layout.eval_dir(run_dir) / RESULTS_FILE
    if max_steps is not None or not path.is_file():
        return None
    try:
        res = EvalResult.load_json(path)
    except CheckpointError:
        return None
    if res.seed != eval_seed or res.step != steps:
        return None
    res.variants = [v for v in res.variants if v.name in variants and v.episodes == episodes]
    return res


def render_experiment(experiment: str, task: str, out: Path) -> dict[str, Path]:
    """Redraw ``out/<experiment>_<task>.md`` and ``.png`` from its ``.json`` records alone."""
    check_choice("experiment", experiment, EXPERIMENTS)
    path = ExperimentRecords.path(out, experiment, task)
    if not path.is_file():
        raise ConfigError(
            f"no records to render: {str(path)!r} does not exist (run the experiment first, "
            f"or point --out at the folder that holds {path.name})"
        )
    return render(ExperimentRecords.load(path), out)


def _parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise ConfigError(
            f"{flag} expects comma-separated integers such as 0,1,2, got {text!r}"
        ) from exc


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``--set`` items as training overrides: ``FIELD=VALUE`` a TrainConfig field (or the
    policy's method, views, crop_size), ``policy.FIELD=VALUE`` a field of its policy; a value is
    JSON where it parses (``30``, ``[32, 64]``, ``true``), else the text. The configs check the
    names and types when the runs are planned."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(f"--set expects FIELD=VALUE or policy.FIELD=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        *path, name = key.replace("-", "_").split(".")
        if path == ["policy"]:
            out.setdefault("policy", {})[name] = value
        elif not path:
            out[name] = value
        else:
            raise ConfigError(f"--set {item!r}: a field is FIELD or policy.FIELD, got {key!r}")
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
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds (default 0)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any other TrainConfig field, e.g. --set n_demos=30, or policy field, e.g. --set "
        "policy.num_inference_steps=16 (a value is JSON where it parses)",
    )
    parser.add_argument(
        "--episodes", type=int, default=30, help="evaluation trials per variant (default 30)"
    )
    parser.add_argument("--variants", default="", help="comma-separated variants (default: all)")
    parser.add_argument(
        "--curve-steps",
        default="",
        help="comma-separated checkpoint steps also scored on the same trials, e.g. 1000,2000 "
        "(the step curve; runs then keep every checkpoint)",
    )
    parser.add_argument(
        "--rows",
        default="",
        help="comma-separated row labels to train and evaluate now, e.g. am,am+aug (default: "
        "all); the table shows every row with records",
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
        "--out",
        default="results",
        help="folder of the records <experiment>_<task>.json, the .md table and the .png chart; "
        "records found there are reused (default: results)",
    )
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="list the runs and whether they are measured, finished or to train",
    )
    parser.add_argument(
        "--render",
        action="store_true",
        help="only redraw the .md table and the .png chart from the .json records in --out",
    )
    # The flags that name a training field take its type and docs.
    add_dataclass_flags(
        parser,
        TrainConfig,
        only=("preset_name", "eval_seed"),
        renames={"preset_name": "preset"},
        values={"preset_name": "cpu", "eval_seed": 0},
        title="training preset and evaluation trials",
    )
    add_dataclass_flags(
        parser,
        TrainConfig,
        only=_TRAINING_FLAGS,
        default_text="the preset's",
        title="training (overrides of the preset)",
    )
    return parser


def main(argv: Sequence[str] | None = None, train_fn: Callable[[Any], Path] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    def body() -> int:
        if args.render:
            paths = render_experiment(args.experiment, args.task, Path(args.out))
            print(Path(paths["markdown"]).read_text())
            return 0
        overrides = _parse_set(args.set)
        overrides.update(collect_overrides(args, {name: name for name in _TRAINING_FLAGS}))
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
            out=Path(args.out),
            overrides=overrides,
            train_fn=train_fn,
            dry_run=args.dry_run,
            max_steps=args.max_steps,
            rows=[r for r in args.rows.split(",") if r] or None,
            curve_steps=_parse_seeds(args.curve_steps, "--curve-steps"),
        )
        if not args.dry_run:
            names = resolve_variants(args.task, variants or None)
            print(comparison_table(args.experiment, args.task, names, results))
            print(f"records, table and chart in {args.out}")
        return 0

    return run_cli(body, "finished runs are kept; rerun the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
