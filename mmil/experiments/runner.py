"""Run an experiment: train what is missing, evaluate what has no record, write the tables.

Every run is evaluated with the same evaluation seed, so trial i starts from the same state for
every row and seed (paired). The output folder gets ``<experiment>_<task>.json`` (every run's
trials, :mod:`mmil.experiments.records`), ``.md`` (the table beside the paper's numbers, with
Wilson intervals, and the paper's claims judged on paired trials, :mod:`mmil.experiments.claims`)
and ``.png``. A (row, seed) found in the ``.json`` is not trained or evaluated again, so a grid
can be completed over several sittings; :func:`render_experiment` redraws the ``.md`` and
``.png`` from the ``.json`` alone. The plan (rows, runs) is :mod:`mmil.experiments.plan`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mmil.config import layout
from mmil.config.identity import run_identity
from mmil.core.atomic import ensure_writable_dir
from mmil.core.locks import DirectoryLock
from mmil.errors import ConfigError, TrainingError, check_choice
from mmil.evaluation.input_masks import resolve_input_masks
from mmil.evaluation.results import EvalResult
from mmil.evaluation.scoring import evaluate, resolve_variants
from mmil.experiments.jobs import Job, LaunchOptions, RowJob, eval_folder, eval_protocol, launch
from mmil.experiments.plan import (
    EXPERIMENTS,
    ROWS,
    EvalFn,
    Row,
    TrainFn,
    is_finished,
    plan_runs,
)
from mmil.experiments.records import ExperimentRecords, RunRecord, render

log = logging.getLogger(__name__)


def run_experiment(experiment: str, task: str, **options: Any) -> dict[str, dict[int, EvalResult]]:
    """One experiment on one task: :func:`run_grid` of one (experiment, task), which documents
    ``options`` (``preset``, ``seeds``, ``episodes``, ``variants``, ``eval_seed``, ...).

    Returns:
        row label -> training seed -> :class:`EvalResult` (empty for a dry run).
    """
    return run_grid([experiment], [task], **options)[(experiment, task)]


@dataclass
class _Part:
    """One (experiment, task) of a grid: its plan and its records file."""

    experiment: str
    task: str
    names: list[str]
    plan: list[tuple[Row, int, Any]]
    path: Path
    records: ExperimentRecords


def run_grid(
    experiments: Sequence[str],
    tasks: Sequence[str],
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
    launch_options: LaunchOptions | None = None,
) -> dict[tuple[str, str], dict[str, dict[int, EvalResult]]]:
    """Train what is missing, evaluate what has no record yet, write the records and the tables
    of every experiment x task, as one set of jobs.

    A (row, seed) whose record with this protocol (``episodes``, ``eval_seed``) is in
    ``out/<experiment>_<task>.json`` is neither trained nor evaluated again, even when its run
    directory is gone; a finished run directory is evaluated without training; a run's own
    ``eval/results.json`` with this protocol (the trainer's final evaluation) is reused. The
    records, the Markdown table and the chart are rewritten as each run lands, so an
    interrupted grid keeps what it measured. ``rows`` (labels) limits what is trained and
    evaluated now; the tables still show every row that has records. ``curve_steps`` also scores
    each run's checkpoints of those steps on the same trials (the step curve, scored here); the
    runs then keep all their checkpoints (``keep_checkpoints`` does not change what is learned,
    so not the run's name). ``launch_options`` says where the runs train and are scored
    (:mod:`mmil.experiments.jobs`: here, one after another, by default; on Ray or submitit).

    A run that rows of several experiments share (the ``am+aug`` of ``overall``, ``regions``
    and ``viewpoints``) is one job, trained once and scored once per test-time masks; each
    experiment keeps its own records file.

    Raises:
        TrainingError: some runs failed on every attempt (after the others' records are
            written).

    Returns:
        (experiment, task) -> row label -> training seed -> :class:`EvalResult` (empty for a
        dry run).
    """
    if not seeds:
        raise ConfigError("seeds must name at least one training seed, e.g. --seeds 0,1,2")
    if not experiments or not tasks:
        raise ConfigError("a grid needs at least one experiment and one task")
    out = Path(out) if out is not None else Path(runs_dir)
    for experiment in experiments:
        check_choice("experiment", experiment, EXPERIMENTS)
    labels = list(dict.fromkeys(row.label for e in experiments for row in ROWS[e]))
    for label in rows or ():  # a row of at least one of the grid's experiments
        check_choice("row", label, labels)
    parts = []
    for experiment in experiments:
        for task in tasks:
            names = resolve_variants(task, variants, (overrides or {}).get("env", ""))
            plan = plan_runs(experiment, task, preset, seeds, Path(runs_dir), dict(overrides or {}))
            if curve_steps:
                plan = [(row, seed, _keeping_curve(cfg, curve_steps)) for row, seed, cfg in plan]
            path = ExperimentRecords.path(out, experiment, task)
            records = (
                ExperimentRecords.load(path)
                if path.is_file()
                else ExperimentRecords(experiment, task)
            )
            records.variants = list(names)
            records.plan = [(row.label, seed, run_identity(cfg)) for row, seed, cfg in plan]
            parts.append(_Part(experiment, task, list(names), plan, path, records))
    if not dry_run:
        # Before hours of training, not when the table is written at the end.
        ensure_writable_dir(runs_dir, "--runs-dir")
        ensure_writable_dir(out, "--out")
    jobs: dict[str, Job] = {}
    for index, part in enumerate(parts):
        _collect_jobs(index, part, parts, jobs, out, rows, dry_run, episodes, eval_seed,
                      num_envs, max_steps)  # fmt: skip

    def on_result(job: Job, landed: list[RunRecord]) -> None:
        touched = set()
        for row_job, record in zip(job.rows, landed):
            part = parts[row_job.part]
            part.records = _save_record(part.path, part.records, record)
            touched.add(row_job.part)
        for index in sorted(touched):
            render(parts[index].records, out)

    failures = launch(
        list(jobs.values()),
        launch_options or LaunchOptions(),
        on_result,
        train_fn=train_fn,
        eval_fn=eval_fn or evaluate,  # the module's name: tests patch it
    )
    for part in [] if dry_run else parts:
        _score_curve(part, rows, curve_steps, episodes, eval_seed, eval_fn or evaluate,
                     num_envs, max_steps, out)  # fmt: skip
        part.records = _save_record(part.path, part.records)
        render(part.records, out)
    if failures:
        raise TrainingError(
            f"{len(failures)} job(s) of the grid failed on every attempt (the records of the "
            "others are written; rerun the command to retry them):\n" + "\n".join(failures)
        )
    return {(p.experiment, p.task): {} if dry_run else p.records.planned() for p in parts}


def _collect_jobs(
    index: int,
    part: _Part,
    parts: Sequence[_Part],
    jobs: dict[str, Job],
    out: Path,
    rows: Sequence[str] | None,
    dry_run: bool,
    episodes: int,
    eval_seed: int,
    num_envs: int,
    max_steps: int | None,
) -> None:
    """Add to ``jobs`` (run directory -> job) what ``part``'s rows lack; print a dry run."""
    others: list[ExperimentRecords] | None = None
    for row, seed, cfg in part.plan:
        run_dir = Path(cfg.runtime.run_dir)
        key = (row.label, seed, run_identity(cfg), episodes, eval_seed, None)
        record = part.records.find(key)
        if record is None:
            if others is None:  # read once, and only when a row lacks a record
                others = _other_records(out, part.experiment, part.task)
            record = _twin_record(others, row, cfg, key)
            if record is not None and not dry_run:
                part.records = _save_record(part.path, part.records, record)
        have = {v.name for v in record.result.variants} if record is not None else set()
        missing = [n for n in part.names if n not in have]
        done = is_finished(run_dir, cfg.optim.steps)
        state = "measured" if not missing else "finished" if done else "train"
        if rows and row.label not in rows:
            state = "skipped: not in --rows"
            missing = []
        log.info("%s seed %d: %s (%s)", row.label, seed, run_dir, state)
        if dry_run:
            prefix = f"{part.experiment}/{part.task} " if len(parts) > 1 else ""
            print(f"{prefix}{row.label:12s} seed {seed}: {run_dir} [{state}]")
            continue
        if not missing:
            continue
        kept = list(record.result.variants) if record is not None else []
        job = jobs.setdefault(
            str(run_dir), Job(cfg, seed, [], episodes, eval_seed, num_envs, max_steps)
        )
        job.rows.append(RowJob(row, key, missing, kept, part=index))


def _score_curve(
    part: _Part,
    rows: Sequence[str] | None,
    curve_steps: Sequence[int],
    episodes: int,
    eval_seed: int,
    eval_fn: EvalFn,
    num_envs: int,
    max_steps: int | None,
    out: Path,
) -> None:
    """Score the step curve's checkpoints of ``part``'s finished runs (here, in the driver)."""
    for row, seed, cfg in part.plan:
        if (rows and row.label not in rows) or not is_finished(
            Path(cfg.runtime.run_dir), cfg.optim.steps
        ):
            continue
        for step in curve_steps:
            scored = _score_step(part.records, row.label, seed, cfg, step, part.names, episodes,
                                 eval_seed, eval_fn, num_envs, max_steps)  # fmt: skip
            if scored is not None:
                part.records = _save_record(part.path, part.records, scored)
                render(part.records, out)


def _other_records(out: Path, experiment: str, task: str) -> list[ExperimentRecords]:
    """The records of ``task``'s other experiments found in ``out``."""
    paths = [
        ExperimentRecords.path(out, other, task) for other in EXPERIMENTS if other != experiment
    ]
    return [ExperimentRecords.load(path) for path in paths if path.is_file()]


def _twin_record(
    others: Sequence[ExperimentRecords], row: Row, cfg: Any, key: tuple
) -> RunRecord | None:
    """The record of the same run under the same protocol in another experiment's records
    (the ``am+aug`` of ``regions`` is the ``am+aug`` of ``overall`` and ``masking``),
    relabelled for ``row``: one run is evaluated once, also after its run directory is gone.
    Only for a row scored with the run's own test-time masks, and only a record scored with
    the same masks."""
    if row.input_masks != "auto":
        return None
    label, seed, identity, episodes, eval_seed, step = key
    masks = resolve_input_masks("auto", cfg.augment.kind)
    for records in others:
        for found in records.runs:
            if (
                found.key()[1:] == (seed, identity, episodes, eval_seed, step)
                and found.result.input_masks == masks
                and not found.result.input_tracker
            ):
                log.info(
                    "%s seed %d: the record of %s's %s", label, seed, records.experiment, found.row
                )
                result = replace(found.result, method=label)
                return replace(found, row=label, result=result)
    return None


def _keeping_curve(cfg: Any, curve_steps: Sequence[int]) -> Any:
    """``cfg`` keeping every checkpoint, after checking each curve step is one it writes."""
    for step in curve_steps:
        if not 0 < step < cfg.optim.steps or step % cfg.runtime.checkpoint_every:
            raise ConfigError(
                f"curve step {step} is not a checkpoint of the run: valid steps are multiples of "
                f"checkpoint_every={cfg.runtime.checkpoint_every} below steps={cfg.optim.steps}"
            )
    keep = max(cfg.runtime.keep_checkpoints, cfg.optim.steps // cfg.runtime.checkpoint_every + 1)
    return cfg.replace(keep_checkpoints=keep)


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
) -> RunRecord | None:
    """The record of checkpoint ``step`` of one run with the variants it lacked scored, if that
    checkpoint is still on disk (None when there is nothing to add)."""
    run_dir = Path(cfg.runtime.run_dir)
    key = (label, seed, run_identity(cfg), episodes, eval_seed, step)
    record = records.find(key)
    have = {v.name for v in record.result.variants} if record is not None else set()
    todo = [n for n in names if n not in have]
    if not todo:
        return None
    if not layout.checkpoint_path(run_dir, step).is_file():
        log.warning(
            "%s seed %d: no checkpoint of step %d in %s, left out of the curve",
            label,
            seed,
            step,
            run_dir,
        )
        return None
    res = eval_fn(
        run_dir,
        variants=todo,
        out=eval_folder(layout.curve_eval_dir(run_dir, step), eval_seed, "auto"),
        step=step,
        **eval_protocol(episodes, eval_seed, num_envs, max_steps),
    )
    res.variants = (list(record.result.variants) if record is not None else []) + [
        v for v in res.variants if v.name in todo
    ]
    res.method, res.step = label, step
    return RunRecord(label, seed, key[2], run_dir.name, episodes, eval_seed, res, step)


def _save_record(
    path: Path, records: ExperimentRecords, record: RunRecord | None = None
) -> ExperimentRecords:
    """Put ``record`` (if any) and this experiment's plan into the records on disk and save
    them; returns what was saved.

    The file is read again under a lock on its folder rather than overwritten with the copy
    this process loaded when it started, hours earlier: two experiments writing the same
    records (other rows, other seeds, or a file restored meanwhile) keep each other's runs.
    """
    with DirectoryLock(path.parent, "experiment records folder", wait=True):
        current = (
            ExperimentRecords.load(path)
            if path.is_file()
            else ExperimentRecords(records.experiment, records.task)
        )
        current.variants = records.variants
        current.merge_plan(records.plan)
        if record is not None:
            current.put(record)
        current.save(path)
    return current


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
