"""Compare two evaluations on the same trials: per variant, both rates and their paired difference.

Usage::

    python -m mmil.compare runs/colour runs/default            # run dirs (their eval/results.json)
    python -m mmil.compare a/results.json results/regions_pick_bottle_from_shelf.json:am+aug
    python -m mmil.compare A B --names "colour shift" default --out compare.md
    python -m mmil.compare R.json:am+aug@all R.json:aug@all  # every training seed, pooled

Each side is an evaluation's ``results.json`` (``python -m mmil.eval``), a run directory (its
``eval/results.json``), or ``RECORDS.json:ROW[@SEED]``, a row of an experiment's records
(``python -m mmil.experiment``; the seed may be left out when the row has one). Trial ``i`` of a
variant is paired with trial ``i`` of the other side, and only if both started from the same
seed: evaluations made with the same ``--seed`` meet the same initial states, others are refused.
``ROW@all`` on both sides pools the training seeds the two rows share, pairing seed 0 with seed
0 and so on (as the experiment's claims do), and leaves out the seeds one row lacks.
The difference carries the Bonett-Price interval of paired proportions
(:func:`mmil.evaluation.stats.paired_difference_interval`), which uses the discordant trials only
and is narrower than comparing the two Wilson intervals when the two policies agree on most
trials. Pooled over two training seeds or more it also carries the seed-level interval
(:func:`mmil.evaluation.stats.seed_bootstrap_interval`, a bootstrap over the shared seeds and
their paired trials), and the verdict then reads that one: a training seed can move a row by 30
points, which the trials' interval does not see.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mmil.config import layout
from mmil.errors import ConfigError
from mmil.evaluation.report import RESULTS_FILE
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.experiments.claims import compare_rows
from mmil.experiments.records import ExperimentRecords

POOLED = "all"  # ROW@all: every training seed of the row


@dataclass(frozen=True)
class Row:
    """One variant's comparison: rates of A and B, A minus B with its trial-paired interval
    (``low``, ``high``) and, over two training seeds or more, its seed-level interval
    (``seed_low``, ``seed_high``), pair and seed counts."""

    variant: str
    a: VariantResult
    b: VariantResult
    difference: float
    low: float
    high: float
    pairs: int
    seeds: int = 1
    seed_low: float | None = None
    seed_high: float | None = None

    @property
    def verdict(self) -> str:
        """``A above`` / ``B above`` when the interval excludes 0, else ``level``: the
        seed-level interval where there is one, else the trial-paired one (one training seed
        or two single evaluations: a comparison of these checkpoints, not of two recipes)."""
        low, high = (
            (self.low, self.high) if self.seed_low is None else (self.seed_low, self.seed_high)
        )
        return "A above" if low > 0 else "B above" if high < 0 else "level"


def load_side(spec: str) -> EvalResult:
    """The evaluation named by ``spec`` (module docstring).

    Raises:
        ConfigError: the file or row does not exist, or the seed is ambiguous; the message lists
            what there is.
        CheckpointError: the file cannot be read as results or records.
    """
    target, row = _source(spec)
    if not row:
        return EvalResult.load_json(target)
    if row.endswith(f"@{POOLED}"):
        raise ConfigError(f"{spec!r}: @{POOLED} names several evaluations; use load_seeds")
    return _record_row(ExperimentRecords.load(target), row, spec)


def load_seeds(spec: str) -> dict[int, EvalResult]:
    """Training seed -> evaluation of ``RECORDS.json:ROW@all``.

    Raises:
        ConfigError: ``spec`` is not of that form, or the row does not exist.
    """
    target, row = _source(spec)
    label, _, seed_text = row.partition("@")
    if seed_text != POOLED:
        raise ConfigError(f"{spec!r} names one evaluation; the seeds of a row are ROW@{POOLED}")
    planned = _planned_row(ExperimentRecords.load(target), label, spec)
    return dict(sorted(planned.items()))


def _source(spec: str) -> tuple[Path, str]:
    """(the results or records file, the ROW[@SEED] after it or "") of ``spec``."""
    path, row = spec, ""
    if ".json:" in spec:
        head, _, row = spec.rpartition(".json:")
        path = head + ".json"
    target = Path(path)
    if target.is_dir():
        target = layout.eval_dir(target) / RESULTS_FILE
        if not target.is_file():
            raise ConfigError(
                f"{spec!r} is a folder without eval/{RESULTS_FILE}: evaluate it first "
                f"(python -m mmil.eval --checkpoint {path})"
            )
    if not target.is_file():
        raise ConfigError(
            f"{spec!r} names no results: give a results.json, a run directory or RECORDS.json:ROW"
        )
    return target, row


def _planned_row(records: ExperimentRecords, label: str, spec: str) -> dict[int, EvalResult]:
    planned = records.planned()
    if label not in planned or not planned[label]:
        measured = ", ".join(k for k, v in planned.items() if v) or "none"
        raise ConfigError(f"{spec!r}: no measured row {label!r}. Measured rows: {measured}")
    return planned[label]


def _record_row(records: ExperimentRecords, row: str, spec: str) -> EvalResult:
    label, _, seed_text = row.partition("@")
    seeds = _planned_row(records, label, spec)
    if seed_text:
        try:
            seed = int(seed_text)
        except ValueError:
            raise ConfigError(f"{spec!r}: seed {seed_text!r} is not an integer") from None
        if seed not in seeds:
            raise ConfigError(
                f"{spec!r}: row {label!r} has no seed {seed}. Its seeds: "
                f"{', '.join(map(str, seeds))}"
            )
        return seeds[seed]
    if len(seeds) > 1:
        raise ConfigError(
            f"{spec!r}: row {label!r} has seeds {', '.join(map(str, seeds))}; name one as "
            f"{label}@SEED, or pool them as {label}@{POOLED}"
        )
    return next(iter(seeds.values()))


def compare(
    a: EvalResult | Mapping[int, EvalResult],
    b: EvalResult | Mapping[int, EvalResult],
    variants: Sequence[str] | None = None,
) -> list[Row]:
    """One :class:`Row` per variant both evaluations measured (or per ``variants``). Either side
    may be one evaluation or, both sides, training seed -> evaluation (:func:`load_seeds`): then
    the seeds both have are paired seed by seed and pooled.

    Raises:
        ConfigError: the tasks differ, the sides share no training seed, a named variant is
            missing on a side, no variant is shared, or a paired trial started from another seed
            on the two sides.
    """
    by_seed_a, by_seed_b = _by_seed(a, b)
    tasks = {r.task for r in [*by_seed_a.values(), *by_seed_b.values()]}
    if len(tasks) > 1:
        raise ConfigError(
            f"the evaluations are of different tasks: {', '.join(map(repr, sorted(tasks)))}"
        )
    pairs = list(zip(by_seed_a.values(), by_seed_b.values(), strict=True))
    names_a = [v.name for v in pairs[0][0].variants]
    shared = [n for n in names_a if all(_has(x, n) and _has(y, n) for x, y in pairs)]
    if variants:
        for name in variants:
            if name not in shared:
                raise ConfigError(
                    f"variant {name!r} is not measured on both sides. Valid choices: "
                    f"{', '.join(shared) or 'none'}"
                )
        shared = list(variants)
    if not shared:
        names_b = sorted({v.name for _, y in pairs for v in y.variants})
        raise ConfigError(
            f"no variant is measured on both sides: A has {', '.join(names_a) or 'none'}, "
            f"B has {', '.join(names_b) or 'none'}"
        )
    return [_row(name, by_seed_a, by_seed_b) for name in shared]


def _by_seed(
    a: EvalResult | Mapping[int, EvalResult], b: EvalResult | Mapping[int, EvalResult]
) -> tuple[Mapping[int, EvalResult], Mapping[int, EvalResult]]:
    """Both sides keyed by training seed, kept to the seeds they share, in the same order."""
    if isinstance(a, EvalResult) and isinstance(b, EvalResult):
        return {0: a}, {0: b}
    if isinstance(a, EvalResult) or isinstance(b, EvalResult):
        raise ConfigError(
            f"one side is a row's training seeds (@{POOLED}) and the other one evaluation: "
            f"pool both sides or name one seed on each"
        )
    shared = [seed for seed in a if seed in b]
    if not shared:
        raise ConfigError(
            f"the two rows share no training seed: A has {', '.join(map(str, a)) or 'none'}, "
            f"B has {', '.join(map(str, b)) or 'none'}"
        )
    return {seed: a[seed] for seed in shared}, {seed: b[seed] for seed in shared}


def _has(result: EvalResult, name: str) -> bool:
    return any(v.name == name for v in result.variants)


def _row(name: str, a: Mapping[int, EvalResult], b: Mapping[int, EvalResult]) -> Row:
    v = compare_rows(name, a, b, [name])
    if not v.pairs:
        raise ConfigError(f"variant {name!r}: the two sides share no trial index")
    pooled_a, pooled_b = (
        VariantResult.pooled(name, a.values()),
        VariantResult.pooled(name, b.values()),
    )
    seed_low, seed_high = v.seed_interval or (None, None)
    low, high = v.interval
    return Row(
        name, pooled_a, pooled_b, v.difference, low, high, v.pairs, v.seeds, seed_low, seed_high
    )


def markdown(rows: Sequence[Row], names: tuple[str, str]) -> str:
    """The comparison as a Markdown table (rates with Wilson 95 % intervals, in %)."""
    a, b = names
    lines = [
        f"| variant | {a} | {b} | {a} minus {b} [95 % trial-paired] {{95 % seed-level}} "
        "| pairs | seeds | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = [row.variant, _rate(row.a), _rate(row.b)]
        cell = f"{100 * row.difference:+.1f} [{100 * row.low:+.1f}, {100 * row.high:+.1f}]"
        if row.seed_low is not None:
            cell += f" {{{100 * row.seed_low:+.1f}, {100 * row.seed_high:+.1f}}}"
        cells.append(cell)
        verdict = {"A above": f"{a} above", "B above": f"{b} above"}.get(row.verdict, "level")
        cells += [str(row.pairs), str(row.seeds), verdict]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _rate(result: VariantResult) -> str:
    low, high = result.interval
    return f"{100 * result.rate:.1f} [{100 * low:.1f}, {100 * high:.1f}] ({result.successes}/{result.episodes})"


def comparison_text(
    a: str, b: str, variants: Sequence[str] | None = None, names: Sequence[str] | None = None
) -> str:
    """The Markdown comparison of sides ``a`` and ``b`` (module docstring: a ``results.json``,
    a run directory or ``RECORDS.json:ROW[@SEED]``, ``ROW@all`` pooling the shared training
    seeds, which the text then names first), per variant of ``variants`` (default: every
    shared one); ``names`` are the two columns' (default A B)."""
    left_side, right_side = (_load(spec) for spec in (a, b))
    rows = compare(left_side, right_side, variants)
    text = markdown(rows, tuple(names) if names else ("A", "B"))
    if isinstance(left_side, dict) and isinstance(right_side, dict):
        paired = [str(seed) for seed in left_side if seed in right_side]
        left = [
            f"{side} {seed}"
            for side, x, y in (("A", left_side, right_side), ("B", right_side, left_side))
            for seed in x
            if seed not in y
        ]
        text = (
            f"Training seeds paired: {', '.join(paired)}"
            + (f" (left out: {', '.join(left)})" if left else "")
            + ".\n\n"
            + text
        )
    return text


def _load(spec: str) -> EvalResult | dict[int, EvalResult]:
    return load_seeds(spec) if spec.endswith(f"@{POOLED}") else load_side(spec)
