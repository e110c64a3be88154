"""The jobs of an experiment grid and where they run: in this process, on Ray, or on submitit.

One :class:`Job` is one run of the grid (one training config and seed): train it unless it is
finished (a run stopped midway resumes from its last checkpoint), then score the variants each
of its rows lacks (rows that share the run, e.g. ``am+mask`` and ``am+mask-gt``, are one job, so
a run is never trained by two jobs at once). :func:`run_job` does it anywhere and returns the
:class:`~mmil.experiments.records.RunRecord` of each row; the driver
(:func:`mmil.experiments.runner.run_experiment`) writes the records as jobs land, under the
records' lock, so a killed driver loses nothing that landed and a rerun of the same command
trains and scores only what has no record.

Launchers (``python -m mmil.experiment ... --launcher``):

- ``local`` (default): the jobs one after another in this process, as before launchers existed;
- ``ray``: one Ray task per job on a running cluster (``--ray-address``, default ``auto``, i.e.
  ``RAY_ADDRESS`` or a cluster started on this machine with ``ray start --head``), each with
  ``--job-threads`` CPUs (and ``--job-gpus`` GPUs) reserved: the precedent is Diffusion
  Policy's Ray multirun, one task per seed;
- ``submitit``: one Slurm job per job through submitit (``--submitit-folder`` holds their logs;
  ``--submitit-cluster local`` runs them as local processes, which the tests use).

A job that fails is reported with the tail of its log (``RUN_DIR/logs/job-<attempt>.log``) and
submitted once more; a job that fails twice is reported and the others go on; the command then
exits non-zero. The worker's torch threads are ``--job-threads``.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from mmil.config import layout
from mmil.errors import CheckpointError, ConfigError, MissingDependencyError, check_choice
from mmil.evaluation.input_masks import resolve_input_masks
from mmil.evaluation.report import RESULTS_FILE
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.experiments.plan import EvalFn, Row, TrainFn, default_train, is_finished
from mmil.experiments.records import RunRecord

log = logging.getLogger(__name__)

#: Where the jobs of a grid run.
LAUNCHERS: tuple[str, ...] = ("local", "ray", "submitit")
#: Attempts per job (a failed job is submitted once more).
ATTEMPTS = 2
#: Lines of a failed job's log shown in its report.
LOG_TAIL = 30


@dataclass
class RowJob:
    """One row's share of a job: the variants it lacks and those its record already has."""

    row: Row
    key: tuple[str, int, str, int, int, int | None]
    missing: list[str]
    kept: list[VariantResult] = field(default_factory=list)
    #: Index of the (experiment, task) whose records the row's record goes to.
    part: int = 0


@dataclass
class Job:
    """One run of a grid and the rows scored on it (see the module docstring).

    Attributes:
        cfg: the run's training config (its ``run_dir`` set).
        seed: the training seed.
        rows: the rows scored on the run, each with what it lacks.
        episodes, eval_seed, num_envs, max_steps: the evaluation protocol (paired trials).
        threads: torch threads of the worker (0: torch's default).
    """

    cfg: Any
    seed: int
    rows: list[RowJob]
    episodes: int
    eval_seed: int
    num_envs: int = 1
    max_steps: int | None = None
    threads: int = 0
    #: The driver's working folder: relative paths (runs, datasets) mean the same in a worker.
    cwd: str = ""

    @property
    def run_dir(self) -> Path:
        return Path(self.cfg.runtime.run_dir)

    @property
    def name(self) -> str:
        return f"{'/'.join(r.row.label for r in self.rows)} seed {self.seed} ({self.run_dir.name})"


def run_job(
    job: Job, train_fn: TrainFn | None = None, eval_fn: EvalFn | None = None
) -> list[RunRecord]:
    """Train ``job``'s run if it is not finished, score each row's missing variants, and
    return the rows' records (see the module docstring)."""
    from mmil.evaluation.scoring import evaluate
    from mmil.trainers.logs import training_curves

    train_fn = train_fn or default_train
    eval_fn = eval_fn or evaluate
    run_dir = job.run_dir
    if not is_finished(run_dir, job.cfg.optim.steps):
        run_dir = Path(train_fn(job.cfg))
    curves = training_curves(run_dir) or None
    records = []
    scored: Scored = {}
    for part in job.rows:
        res = row_result(job, part, run_dir, eval_fn, scored)
        records.append(
            RunRecord(
                part.row.label,
                job.seed,
                part.key[2],
                run_dir.name,
                job.episodes,
                job.eval_seed,
                res,
                training=curves,
            )
        )
    return records


#: What one job has scored, per (test-time masks, tracker): the evaluation it came from and
#: each variant's result, so rows of two experiments sharing a run are scored once.
Scored = dict[tuple[str, str | None], tuple[EvalResult, dict[str, VariantResult]]]


def row_result(
    job: Job, part: RowJob, run_dir: Path, eval_fn: EvalFn, scored: Scored | None = None
) -> EvalResult:
    """One row's evaluation of a finished run: its record's variants, then those it lacked,
    taken from ``scored`` (what this job already measured with the row's masks and tracker),
    found in the run's own evaluation with this protocol, or scored now."""
    row, cfg = part.row, job.cfg
    scored = {} if scored is None else scored
    key = (row.input_masks, row.input_tracker)
    done = scored[key][1] if key in scored else {}
    need = [n for n in part.missing if n not in done]
    if need:
        # The trainer's own evaluation used the run's own masks; a row of other test-time
        # masks is scored into a folder of its own. An evaluation found there with this
        # protocol (the trainer's, or one whose record was not written) is reused.
        out_dir = eval_folder(
            layout.eval_dir(run_dir), job.eval_seed, row.input_masks, row.input_tracker
        )
        own = own_evaluation(
            out_dir, need, job.episodes, job.eval_seed, cfg.optim.steps, job.max_steps, row, cfg
        )
        measured = list(own.variants) if own is not None else []
        todo = [n for n in need if n not in {v.name for v in measured}]
        res = own  # every variant measured by the trainer: keep its weights and step
        if todo:
            masks = {} if row.input_masks == "auto" else {"input_masks": row.input_masks}
            # A tracked row without a tracker of its own tracks with the training tracker, as
            # every record of it did before runs had a test-time tracker (eval.tracker).
            tracked = resolve_input_masks(row.input_masks, cfg.augment.kind) == "tracked"
            tracker = row.input_tracker or ("train" if tracked else None)
            if tracker is not None:
                masks["input_tracker"] = tracker
            res = eval_fn(
                run_dir,
                variants=todo,
                out=out_dir,
                **eval_protocol(job.episodes, job.eval_seed, job.num_envs, job.max_steps),
                **masks,
            )
            measured += [v for v in res.variants if v.name in todo]
        scored[key] = (res, {**done, **{v.name: v for v in measured}})
    template, done = scored[key]  # a row job always lacks a variant, so it scored or found one
    variants = part.kept + [done[n] for n in part.missing]
    return replace(template, variants=variants, method=row.label)


def eval_folder(
    base: Path, eval_seed: int, input_masks: str, input_tracker: str | None = None
) -> Path:
    """Where one evaluation of a run writes its report: the run's eval folder for its own
    masks on the test trials (seed 0, what the trainer's final evaluation writes), a subfolder
    per other trial seed, per other test-time masks and per other tracker of them, so no
    evaluation overwrites another."""
    out = base if eval_seed == 0 else base / f"trials-{eval_seed}"
    out = out if input_masks == "auto" else out / f"masks-{input_masks}"
    if input_tracker is None:
        return out
    return out / ("tracker-" + re.sub(r"[^\w.-]+", "_", input_tracker))


def eval_protocol(episodes: int, eval_seed: int, num_envs: int, max_steps: int | None) -> dict:
    """The :class:`~mmil.evaluation.config.EvalConfig` fields every run of an experiment
    shares (paired trials)."""
    return {"episodes": episodes, "seed": eval_seed, "num_envs": num_envs, "max_steps": max_steps}


def own_evaluation(
    out_dir: Path,
    variants: Sequence[str],
    episodes: int,
    eval_seed: int,
    steps: int,
    max_steps: int | None,
    row: Row,
    cfg: Any,
) -> EvalResult | None:
    """``out_dir/results.json`` (the trainer's final evaluation writes the run's own) reduced to
    the ``variants`` measured with this protocol on the final weights with the row's test-time
    masks and tracker, else None."""
    path = out_dir / RESULTS_FILE
    if max_steps is not None or not path.is_file():
        return None
    try:
        res = EvalResult.load_json(path)
    except CheckpointError:
        return None
    masks = resolve_input_masks(row.input_masks, cfg.augment.kind)
    if (res.seed, res.step, res.input_masks, res.input_tracker) != (
        eval_seed,
        steps,
        masks,
        row.input_tracker or "",
    ):
        return None
    res.variants = [v for v in res.variants if v.name in variants and v.episodes == episodes]
    return res


def job_entry(job: Job, attempt: int = 1) -> list[RunRecord]:
    """What a worker runs: :func:`run_job` with the job's threads, logging into
    ``RUN_DIR/logs/job-<attempt>.log`` (the report of a failure shows its tail)."""
    import torch

    if job.cwd:
        os.chdir(job.cwd)
    if job.threads > 0:
        torch.set_num_threads(job.threads)
    path = job_log(job, attempt)
    path.parent.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    level = root.level
    root.addHandler(handler)
    root.setLevel(min(level, logging.INFO) if level else logging.INFO)
    try:
        log.info("job %s, attempt %d", job.name, attempt)
        return run_job(job)
    except BaseException:
        log.exception("job %s failed", job.name)
        raise
    finally:
        root.removeHandler(handler)
        root.setLevel(level)
        handler.close()


def job_log(job: Job, attempt: int) -> Path:
    """The log file of one attempt of ``job``."""
    return job.run_dir / layout.LOG_DIR / f"job-{attempt}.log"


def _report_failure(job: Job, attempt: int, exc: BaseException) -> str:
    path = job_log(job, attempt)
    tail = path.read_text().splitlines()[-LOG_TAIL:] if path.is_file() else []
    again = "submitted once more" if attempt < ATTEMPTS else "not retried again"
    lines = [f"job {job.name} failed (attempt {attempt}, {again}): {exc!r}"]
    if tail:
        lines += [f"  last lines of {path}:", *(f"    {line}" for line in tail)]
    message = "\n".join(lines)
    log.error("%s", message)
    return message


@dataclass(frozen=True)
class LaunchOptions:
    """Where and with what the jobs run (the ``--launcher`` flags of ``mmil.experiment``).

    Attributes:
        launcher: one of :data:`LAUNCHERS`.
        threads: CPUs (torch threads) per job; 0 keeps torch's default (``local`` only).
        gpus: GPUs per job (``ray``, ``submitit``).
        ray_address: the Ray cluster (``auto``: ``RAY_ADDRESS`` or one on this machine).
        submitit_folder: where submitit keeps its job files and logs.
        submitit_cluster: submitit's cluster (None: Slurm where available, ``local``: local
            processes).
        timeout_min: submitit's time limit per job (minutes).
        slurm: other submitit parameters, e.g. ``{"slurm_partition": "gpu"}``.
    """

    launcher: str = "local"
    threads: int = 0
    gpus: int = 0
    ray_address: str = "auto"
    submitit_folder: str = "runs/submitit"
    submitit_cluster: str | None = None
    timeout_min: int = 24 * 60
    slurm: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_choice("launcher", self.launcher, LAUNCHERS)
        if self.threads < 0 or self.gpus < 0:
            raise ConfigError(
                f"--job-threads and --job-gpus must be >= 0, got {self.threads}, {self.gpus}"
            )
        if self.launcher != "local" and self.threads == 0:
            raise ConfigError(
                f"launcher {self.launcher!r} reserves CPUs per job: give --job-threads N (>= 1)"
            )


def launch(
    jobs: Sequence[Job],
    options: LaunchOptions,
    on_result: Callable[[Job, list[RunRecord]], None],
    train_fn: TrainFn | None = None,
    eval_fn: EvalFn | None = None,
) -> list[str]:
    """Run ``jobs`` where ``options`` say, calling ``on_result`` in this process as each lands.

    Other ``train_fn``/``eval_fn`` than the real ones (tests' fakes) run ``local`` only, one
    job after another without retries (an error propagates); the real ones run in every
    launcher's workers, each job logged and retried once.

    Returns:
        The reports of the jobs that failed on every attempt (empty when all landed).
    """
    from mmil.evaluation.scoring import evaluate

    jobs = [replace(job, threads=options.threads) for job in jobs]
    real = train_fn in (None, default_train) and eval_fn in (None, evaluate)
    if options.launcher == "local":
        if not real:
            for job in jobs:
                on_result(job, run_job(job, train_fn, eval_fn))
            return []
        return _launch_local(jobs, on_result)
    if not real:
        raise ConfigError(f"launcher {options.launcher!r} runs the real trainer and evaluation")
    cwd = os.getcwd()
    jobs = [replace(job, cwd=cwd) for job in jobs]
    prepare_datasets(jobs)
    if options.launcher == "ray":
        return _launch_ray(jobs, options, on_result)
    return _launch_submitit(jobs, options, on_result)


def prepare_datasets(jobs: Sequence[Job]) -> None:
    """Collect here, before any job starts, the default datasets that the jobs to train lack.

    Jobs running at once would otherwise race to collect the same dataset (one of them refused
    by its lock), and which run's seed collected it would depend on which job started first; here
    it is the first job in the plan's order, as when the grid runs one job after another.
    """
    from mmil.trainers.pipeline import prepare_demos

    seen: set[Path] = set()
    for job in jobs:
        if is_finished(job.run_dir, job.cfg.optim.steps) or layout.list_checkpoints(job.run_dir):
            continue  # trained or resuming: its dataset is there already
        directory = job.cfg.resolved_dataset_dir().resolve()
        if directory not in seen:
            seen.add(directory)
            prepare_demos(job.cfg)


def _launch_local(jobs: Sequence[Job], on_result: Callable) -> list[str]:
    failures = []
    for job in jobs:
        # The same path as a worker's, so a local grid logs and retries alike.
        for attempt in range(1, ATTEMPTS + 1):
            try:
                records = job_entry(job, attempt)
            except Exception as exc:  # Ctrl-C and SystemExit still stop the grid
                report = _report_failure(job, attempt, exc)
                if attempt == ATTEMPTS:
                    failures.append(report)
                continue
            on_result(job, records)
            break
    return failures


def _launch_ray(jobs, options: LaunchOptions, on_result) -> list[str]:
    try:
        import ray
    except ImportError as exc:
        raise MissingDependencyError("launcher 'ray' needs ray: pip install 'mmil[ray]'") from exc
    if not ray.is_initialized():
        try:
            ray.init(address=options.ray_address, log_to_driver=False)
        except ConnectionError as exc:
            raise ConfigError(
                f"no Ray cluster at --ray-address {options.ray_address!r}: start one (ray start "
                "--head) or give its address (ray://host:10001 or host:6379)"
            ) from exc
    remote = ray.remote(num_cpus=options.threads, num_gpus=options.gpus, max_retries=0)(job_entry)
    pending = {remote.remote(job, 1): (job, 1) for job in jobs}
    failures = []
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        job, attempt = pending.pop(done[0])
        try:
            records = ray.get(done[0])
        except Exception as exc:  # a task's error or a lost worker
            report = _report_failure(job, attempt, exc)
            if attempt < ATTEMPTS:
                pending[remote.remote(job, attempt + 1)] = (job, attempt + 1)
            else:
                failures.append(report)
            continue
        on_result(job, records)
    return failures


def _launch_submitit(jobs, options: LaunchOptions, on_result) -> list[str]:
    try:
        import submitit
    except ImportError as exc:
        raise MissingDependencyError(
            "launcher 'submitit' needs submitit: pip install 'mmil[submitit]'"
        ) from exc
    executor = submitit.AutoExecutor(
        folder=options.submitit_folder, cluster=options.submitit_cluster
    )
    params: dict[str, Any] = {
        "timeout_min": options.timeout_min,
        "cpus_per_task": options.threads,
        "tasks_per_node": 1,
        "nodes": 1,
        **options.slurm,
    }
    if options.gpus:
        params["gpus_per_node"] = options.gpus
    executor.update_parameters(**params)
    pending = [(executor.submit(job_entry, job, 1), job, 1) for job in jobs]
    failures = []
    while pending:
        still = []
        for handle, job, attempt in pending:
            if not handle.done():
                still.append((handle, job, attempt))
                continue
            try:
                records = handle.result()
            except Exception as exc:  # the job's error, or the scheduler's
                report = _report_failure(job, attempt, exc)
                if attempt < ATTEMPTS:
                    still.append((executor.submit(job_entry, job, attempt + 1), job, attempt + 1))
                else:
                    failures.append(report)
                continue
            on_result(job, records)
        pending = still
        if pending:
            time.sleep(1.0)
    return failures
