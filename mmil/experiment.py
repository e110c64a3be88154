"""The paper's experiments as commands: train (reusing finished runs), evaluate, compare.

Usage::

    python -m mmil.experiment overall    --task pick_bottle_from_shelf [--preset cpu] [--seeds 0,1,2]
    python -m mmil.experiment viewpoints --task place_banana_on_plate
    python -m mmil.experiment regions    --task pick_bottle_from_shelf [--episodes 30] [--dry-run]
    python -m mmil.experiment regions    --task pick_bottle_from_shelf --render
    python -m mmil.experiment overall,viewpoints,regions \
        --task pick_bottle_from_shelf,place_banana_on_plate --seeds 0,1,2,3 \
        --launcher ray --job-threads 4      # the whole grid as one set of jobs

Rows per experiment (the paper's tables):

- ``overall``: original, vib_h+aug, vib_f+aug, vib_hf+aug, am+aug;
- ``viewpoints``: am+aug seeing in_hand (o_h, o_p), head (o_f, o_p) or both;
- ``regions``: am only, aug only (original + fractal PixMix), am+aug;
- ``masking`` (beyond the paper): below.

Each (row, training seed) is one training run in ``--runs-dir``, named after a hash of its
resolved training config: the same config always maps to the same directory, and a run whose
final checkpoint exists is not trained again, also when another row of the same config trained
it (viewpoints' ``both`` is the ``am+aug`` of the other two experiments). Every run is evaluated with the same
``--eval-seed``, so trial i starts from the same state for every row and seed (paired). The
``--out`` folder (default ``results/``) gets ``<experiment>_<task>.json`` (every run's trials,
:mod:`mmil.experiments.records`), ``.md`` (the table beside the paper's numbers, with Wilson
intervals, and the paper's claims judged on paired trials, :mod:`mmil.experiments.claims`) and
``.png``. A (row, seed) found in the ``.json`` is not trained or evaluated again, so a grid can
be completed over several sittings; ``--render`` redraws the ``.md`` and ``.png`` from the
``.json`` alone.

``--trials dev`` scores the same runs on the development trials instead (eval seed 1000,
records under ``results/dev``): settings and recipes are chosen there, and the reported tables
(``--trials test``, the default seed 0) are left untouched by the choices.

Beyond the paper, ``masking`` (rows am+aug, am+aug-masked, am+mask, am+mask-gt, am+mask-rigid)
scores backgrounds masked at test time: the am+aug run with tracked masks in its rollouts, a run
trained on masked backgrounds (``--aug mask``) with its tracked masks, with the simulator's and
with the rigid-part tracker's. ``recipes`` (rows original, aug, am+aug, am+mask, and
am+mask+objmix: AM + Mask whose task pixels are PixMixed in training too) compares the recipes
on any task, also in another simulator: ``--env FACTORY`` collects the demos with that env's
scripted expert and scores every run in it (``TrainConfig.data.env``), e.g.::

    python -m mmil.experiment recipes --env mmil.envs.metaworld:make_env --task pick-place-v3 \
        --set detector=gt --variants id,light_2,table_texture_2 --out results/metaworld
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mmil.config.sections import SECTIONS, short_name
from mmil.config.train_config import add_train_flags
from mmil.core.flags import collect_overrides
from mmil.errors import ConfigError, check_choice, check_fields, run_cli
from mmil.evaluation.scoring import resolve_variants
from mmil.evaluation.trial_seeds import TRIAL_SETS
from mmil.experiments.jobs import LAUNCHERS, LaunchOptions
from mmil.experiments.plan import (  # noqa: F401  (the names users import from here)
    EXPERIMENTS,
    ROWS,
    Row,
    default_train,
    is_finished,
    plan_runs,
)
from mmil.experiments.records import comparison_table
from mmil.experiments.runner import render_experiment, run_experiment, run_grid  # noqa: F401

log = logging.getLogger(__name__)

#: Training fields with a flag of their own (the others through ``--set``).
_TRAINING_FLAGS: tuple[str, ...] = ("steps", "device", "env", "logger")


def _parse_seeds(text: str, flag: str = "--seeds") -> list[int]:
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError as exc:
        raise ConfigError(
            f"{flag} expects comma-separated integers such as 0,1,2, got {text!r}"
        ) from exc


def _parse_set(items: Sequence[str]) -> dict[str, Any]:
    """``--set`` items as training overrides: ``FIELD=VALUE`` a TrainConfig field by its short
    name (or the policy's method, views, crop_size), ``SECTION.FIELD=VALUE`` a field of a
    section (``optim.steps``: taken by its short name), ``policy.FIELD=VALUE`` a field of its
    policy; a value is JSON where it parses (``30``, ``[32, 64]``, ``true``), else the text. The
    configs check the names and types when the runs are planned."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep:
            raise ConfigError(
                f"--set expects FIELD=VALUE, SECTION.FIELD=VALUE or policy.FIELD=VALUE, got {item!r}"
            )
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        *path, name = key.replace("-", "_").split(".")
        if path == ["policy"]:
            out.setdefault("policy", {})[name] = value
        elif len(path) == 1 and path[0] in SECTIONS:
            check_fields(SECTIONS[path[0]], [name])
            out[short_name(SECTIONS[path[0]], name)] = value
        elif not path:
            out[name] = value
        else:
            raise ConfigError(
                f"--set {item!r}: a field is FIELD or policy.FIELD or SECTION.FIELD (SECTION one "
                f"of {', '.join(SECTIONS)}), got {key!r}"
            )
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mmil.experiment",
        description="Run one of the paper's experiments (or the recipes grid, also on another simulator with --env): train (reusing finished runs), evaluate with identical trial seeds, compare with the paper.",
    )
    parser.add_argument(
        "experiment",
        help=f"one of {', '.join(EXPERIMENTS)}, or several comma-separated: one grid, a run "
        "that several experiments share trained and scored once",
    )
    parser.add_argument(
        "--task",
        required=True,
        help="pick_bottle_from_shelf or place_banana_on_plate, or a task of --env's simulator "
        "(e.g. pick-place-v3)",
    )
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds (default 0)")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="any other TrainConfig field, e.g. --set n_demos=30 or --set data.n_demos=30, or policy field, e.g. --set "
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
        "--trials",
        choices=tuple(TRIAL_SETS),
        default=None,
        help="named evaluation trials: test (eval seed 0, the reported tables; --out results) "
        "or dev (eval seed 1000, where settings and recipes are chosen; --out results/dev). "
        "Default: --eval-seed and --out as given",
    )
    parser.add_argument(
        "--out",
        default=None,
        help="folder of the records <experiment>_<task>.json, the .md table and the .png chart; "
        "records found there are reused (default: results, results/dev for --trials dev)",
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
    grid = parser.add_argument_group(
        "where the runs train (mmil.experiments.jobs): one job per run, records written as they land"
    )
    grid.add_argument(
        "--launcher",
        choices=LAUNCHERS,
        default="local",
        help="local (one after another in this process), ray (one task per run on a Ray "
        "cluster) or submitit (one Slurm job per run)",
    )
    grid.add_argument(
        "--job-threads",
        type=int,
        default=0,
        help="CPUs (torch threads) reserved per job; required by ray and submitit (default 0: "
        "torch's own count, local only)",
    )
    grid.add_argument("--job-gpus", type=int, default=0, help="GPUs per job (ray, submitit)")
    grid.add_argument(
        "--ray-address",
        default="auto",
        help="the Ray cluster (default auto: RAY_ADDRESS, or one started here by ray start --head)",
    )
    grid.add_argument(
        "--submitit-folder", default="runs/submitit", help="submitit's job files and logs"
    )
    grid.add_argument(
        "--submitit-cluster",
        default=None,
        help="submitit's cluster: default Slurm where available; local runs local processes",
    )
    grid.add_argument(
        "--timeout-min", type=int, default=24 * 60, help="submitit time limit per job (minutes)"
    )
    # The flags that name a training field take its type and docs.
    add_train_flags(
        parser,
        ("preset_name", "eval_seed"),
        renames={"preset_name": "preset"},
        values={"preset_name": "cpu", "eval_seed": 0},
        title="training preset and evaluation trials",
    )
    add_train_flags(
        parser,
        _TRAINING_FLAGS,
        default_text="the preset's",
        title="training (overrides of the preset)",
    )
    return parser


def main(argv: Sequence[str] | None = None, train_fn: Callable[[Any], Path] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")

    def body() -> int:
        if args.trials is not None:
            chosen = TRIAL_SETS[args.trials]
            if args.eval_seed not in (0, chosen):
                raise ConfigError(
                    f"--trials {args.trials} is eval seed {chosen}, and --eval-seed is "
                    f"{args.eval_seed}: give one of them"
                )
            args.eval_seed = chosen
        if args.out is None:
            args.out = "results/dev" if args.trials == "dev" else "results"
        experiments = [e.strip() for e in args.experiment.split(",") if e.strip()]
        tasks = [t.strip() for t in args.task.split(",") if t.strip()]
        for name in experiments:
            check_choice("experiment", name, EXPERIMENTS)
        if not experiments or not tasks:
            raise ConfigError("give at least one experiment and one --task")
        if args.render:
            for experiment in experiments:
                for task in tasks:
                    paths = render_experiment(experiment, task, Path(args.out))
                    print(Path(paths["markdown"]).read_text())
            return 0
        overrides = _parse_set(args.set)
        overrides.update(collect_overrides(args, {name: name for name in _TRAINING_FLAGS}))
        seeds = _parse_seeds(args.seeds)
        variants = [v for v in args.variants.split(",") if v]
        results = run_grid(
            experiments,
            tasks,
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
            launch_options=LaunchOptions(
                launcher=args.launcher,
                threads=args.job_threads,
                gpus=args.job_gpus,
                ray_address=args.ray_address,
                submitit_folder=args.submitit_folder,
                submitit_cluster=args.submitit_cluster,
                timeout_min=args.timeout_min,
            ),
        )
        if not args.dry_run:
            for (experiment, task), planned in results.items():
                names = resolve_variants(task, variants or None, overrides.get("env", ""))
                print(comparison_table(experiment, task, names, planned))
            print(f"records, tables and charts in {args.out}")
        return 0

    return run_cli(body, "finished runs are kept; rerun the same command to continue")


if __name__ == "__main__":
    sys.exit(main())
