"""What an experiment trains: its rows, and one training run per (row, seed).

Each (row, training seed) is one run in the runs folder, named after a hash of its resolved
training config (:func:`mmil.config.identity.run_identity`): the same config always maps to the
same directory, and a run whose final checkpoint exists is not trained again, also when another
row of the same config trained it (viewpoints' ``both`` is the ``am+aug`` of ``overall`` and
``regions``). :mod:`mmil.experiments.runner` trains and scores the plan; ``python -m
mmil.experiment`` is its command.
"""

from __future__ import annotations

import glob
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from mmil.config import layout
from mmil.config.identity import RESUMABLE_FIELDS, run_identity
from mmil.config.train_config import TrainConfig, unread_fields
from mmil.errors import ConfigError, check_choice
from mmil.evaluation.results import EvalResult
from mmil.keys import CAMERAS, HEAD, IN_HAND

log = logging.getLogger(__name__)

#: The paper's experiments, by name, and (beyond the paper) ``masking``: backgrounds masked at
#: test time (:mod:`mmil.evaluation.input_masks`), and ``recipes``: the recipes a user
#: compares on any task, also of another simulator (``--env``).
EXPERIMENTS: tuple[str, ...] = ("overall", "viewpoints", "regions", "masking", "recipes")


@dataclass(frozen=True)
class Row:
    """One row of an experiment table: a label, the training fields that make it, and the
    test-time masks of its rollouts (``auto``: what the run was trained with). ``views`` None:
    every camera of the demos (the built-in robot's two, or those of the env's dataset).

    A row with ``run`` set is the run of row ``run`` evaluated with other test-time masks (or
    ``input_tracker``, another tracker of them): the same training (one run serves both rows),
    other rollouts. ``fields``: training fields the row sets itself (``(name, value)`` pairs), a
    recipe that is more than a method and an augmentation; they win over ``--set``.
    """

    label: str
    method: str
    aug: str
    views: tuple[str, ...] | None = None
    input_masks: str = "auto"
    run: str | None = None
    input_tracker: str | None = None
    fields: tuple[tuple[str, Any], ...] = ()

    @property
    def run_label(self) -> str:
        """The label that names the row's run directory: ``run`` where set, else ``label``."""
        return self.run or self.label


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
    "masking": (
        Row("am+aug", "am", "fractal"),
        Row("am+aug-masked", "am", "fractal", input_masks="tracked", run="am+aug"),
        Row("am+mask", "am", "mask"),
        Row("am+mask-gt", "am", "mask", input_masks="gt", run="am+mask"),
        Row(
            "am+mask-rigid",
            "am",
            "mask",
            input_masks="tracked",
            run="am+mask",
            input_tracker="flow:rigid",
        ),  # fmt: skip
    ),
    # The rows a user compares on a benchmark of their own (``--env``, e.g. Meta-World): the
    # original DP, augmentation only, the paper's proposal and the masked candidate recipe.
    "recipes": (
        Row("original", "original", "none"),
        Row("aug", "original", "fractal"),
        Row("am+aug", "am", "fractal"),
        Row("am+mask", "am", "mask"),
        # AM + Mask whose task pixels are PixMixed too in training (docs/MASKS.md), so that a
        # re-textured task object is not a scene it has never seen; p = 0.5 chosen on Meta-World
        # drawer-open's development trials (results/metaworld/dev, the only value tried).
        Row("am+mask+objmix", "am", "mask", fields=(("aug_object_p", 0.5),)),
    ),
}


#: Training fields an experiment sets itself, and where each comes from.
PLANNED_FIELDS: dict[str, str] = {
    "task": "is --task",
    "method": "is each row's (--rows chooses rows)",
    "aug": "is each row's (--rows chooses rows)",
    "views": "are each row's (--rows chooses rows)",
    "seed": "is each run's training seed (--seeds)",
    "run_dir": "is named after the run's config under --runs-dir",
    "final_eval": "is the experiment's own evaluation (--episodes, --variants)",
    "eval_tracker": "is each row's (the training tracker, or the row's input_tracker)",
    "preset_name": "is --preset",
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

    run_dir = Path(config.runtime.run_dir)
    if layout.list_checkpoints(run_dir):
        overrides = {k: getattr(config, k) for k in RESUMABLE_FIELDS if k != "run_dir"}
        return Path(train(resume=run_dir, resume_overrides=overrides).run_dir)
    return Path(train(config).run_dir)


def is_finished(run_dir: Path, steps: int) -> bool:
    """True if ``run_dir`` holds the checkpoint of its final step ``steps`` (the trainer always
    writes one when a run completes; an interrupted run lacks it and is resumed by training)."""
    return layout.checkpoint_path(run_dir, steps).is_file()


def _twin(runs_dir: Path, task: str, seed: int, identity: str, steps: int) -> Path | None:
    """A run of the same identity under any row's name, e.g. viewpoints' ``both`` is the
    ``am+aug`` row of ``overall`` and ``regions``: one training serves all three. A finished run
    first; else the stopped one furthest on (it resumes from its last checkpoint rather than a
    twin starting from step 0; the run's lock refuses a second writer while one trains it)."""
    twins = sorted(Path(runs_dir).glob(f"{glob.escape(task)}-*-s{seed}-{identity}"))
    finished = [twin for twin in twins if is_finished(twin, steps)]
    if finished:
        return finished[0]
    started = [(done[-1], twin) for twin in twins if (done := layout.checkpoint_steps(twin))]
    return max(started, key=lambda item: item[0])[1] if started else None


def plan_runs(
    experiment: str,
    task: str,
    preset: str,
    seeds: Sequence[int],
    runs_dir: Path,
    overrides: dict[str, Any],
) -> list[tuple[Row, int, Any]]:
    """Every (row, seed, TrainConfig with its run_dir) of ``experiment``. Overrides of the
    augmentation (:data:`~mmil.config.train_config.AUG_FIELDS`, e.g. ``--set aug_colour_p=0.5``) apply to
    the rows with augmentation only, those of a VIB (:data:`~mmil.config.train_config.VIB_FIELDS`, e.g.
    ``--set vib_warmup=1000``) to the VIB rows only: another row learns the same whatever they
    are, so it keeps its run (and its records)."""
    check_choice("experiment", experiment, EXPERIMENTS)
    # The method and views are policy fields too (--set policy.method=...).
    policy = overrides.get("policy") if isinstance(overrides.get("policy"), dict) else {}
    owned = sorted({*overrides, *policy} & PLANNED_FIELDS.keys())
    if owned:
        raise ConfigError(
            f"{', '.join(owned)} cannot be overridden in an experiment: "
            + "; ".join(f"{name} {PLANNED_FIELDS[name]}" for name in owned)
        )
    plan = []
    for row in ROWS[experiment]:
        ignored = unread_fields(row.method, row.aug)
        own = {k: v for k, v in overrides.items() if k not in ignored}
        if own != overrides:
            log.info("%s: %s do not apply to it", row.label, sorted(overrides.keys() - own.keys()))
        mine = dict(row.fields)
        if mine.keys() & own.keys():
            log.info("%s: its own %s win over --set", row.label, sorted(mine.keys() & own.keys()))
        for seed in seeds:
            fields = {**own, **mine, "task": task, "method": row.method, "aug": row.aug}
            fields["seed"] = seed
            # The runs of one grid share the tracker's group (W&B group, MLflow experiment).
            fields.setdefault("log_group", f"{experiment}-{task}")
            if row.views is not None:
                fields["views"] = row.views
            cfg = TrainConfig.preset(preset, **fields)
            identity = run_identity(cfg)
            name = f"{task}-{row.run_label.replace('+', '_')}-s{seed}-{identity}"
            run_dir = _twin(runs_dir, task, seed, identity, cfg.optim.steps) or runs_dir / name
            cfg = TrainConfig.preset(preset, **fields, run_dir=str(run_dir), final_eval=False)
            plan.append((row, seed, cfg))
    return plan
