"""Copy the experiments' tables (``results/<experiment>_<task>.md``) into the results documents.

``python -m mmil.experiment ... `` rewrites ``results/<experiment>_<task>.md`` after every run;
this puts each of those files, folded (``<details>``), between the README's markers
``<!-- results:begin -->`` and ``<!-- results:end -->``, so that the README shows every table
beside the paper's numbers. Between ``<!-- runs:begin -->`` and ``<!-- runs:end -->`` (when the
README has them) it writes the grid's progress, drawn from the records
(``results/<experiment>_<task>.json``): which rows are measured at which training seeds, and
which of the grid's seeds (:data:`GRID_SEEDS`) each row still lacks; between
``<!-- claims:begin -->`` and ``<!-- claims:end -->`` the paper's claims judged on all the
records (:data:`mmil.experiments.claims.PAPER_CLAIMS`, training seeds pooled) and, per task, the
proposal against every other row of each experiment on every variant. A number in the prose is
written as a fact, ``<!-- fact:NAME -->VALUE<!-- /fact -->``, and VALUE is recomputed from the
records (:func:`fact`): ``rate:EXPERIMENT:TASK:ROW:VARIANT[:SEED]`` (the row's rate pooled over
its training seeds, or of one seed, %), ``diff:EXPERIMENT:TASK:ROW_A:ROW_B:VARIANT`` (A minus B with both intervals,
:func:`mmil.experiments.claims.difference_cell`), ``seeds:EXPERIMENT:TASK:ROW`` and
``file:RESULTS.json:VARIANT`` (one evaluation's rate, %), ``spread`` (the largest
difference between two training seeds of one row on one variant) and ``kl:EXPERIMENT:TASK:ROW:SEED``
(the run's KL over the last quarter of training, from its record's curve); an EXPERIMENT
``FOLDER/NAME`` reads the records of ``results/FOLDER``: ``dev/masking`` the development trials',
``dev/vib_beta_0.0001/overall`` a sweep's, ``metaworld/recipes`` with a TASK of another simulator (``drawer-open-v3``) the Meta-World grid's.
``--check`` only reports whether the README is up to date (exit 1 when it is not, also when a
fact names a row, variant or seed the records lack).

Usage::

    python scripts/readme_results.py [--doc FILE ...] [--results results] [--check]

Without ``--doc`` it fills :data:`DOCS` (README.md and docs/RESULTS.md).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from mmil.core.atomic import atomic_write_text
from mmil.envs import TASKS
from mmil.errors import MmilError
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.experiments.claims import (
    ABOVE,
    BELOW,
    INTERVALS_HEADER,
    NOT_RUN,
    PAPER_CLAIMS,
    PROPOSAL_ROWS,
    compare_rows,
    difference_cell,
    judge,
    proposal_differences,
)
from mmil.experiments.paper import ROW_TITLES, VARIANT_TITLES
from mmil.experiments.plan import EXPERIMENTS, ROWS
from mmil.experiments.records import ExperimentRecords

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
RUNS_BEGIN, RUNS_END = "<!-- runs:begin -->", "<!-- runs:end -->"
CLAIMS_BEGIN, CLAIMS_END = "<!-- claims:begin -->", "<!-- claims:end -->"

#: The training seeds of the full grid (the README's loop runs ``--seeds 0,1``).
GRID_SEEDS: tuple[int, ...] = (0, 1, 2, 3)


def section(path: Path) -> str:
    """One results file as a folded README section: its title as the summary, its headings
    demoted below the README's."""
    lines = path.read_text().strip().splitlines()
    title = lines[0].lstrip("# ").strip() if lines and lines[0].startswith("# ") else path.stem
    body = [("##" + line) if line.startswith("## ") else line for line in lines[1:]]
    summary = f"{title} (<code>{path.as_posix()}</code>)"
    return "\n".join(["<details>", f"<summary>{summary}</summary>", "", *body, "", "</details>"])


def render(results: Path) -> str:
    """The README region: every results file of the known experiments, in a fixed order."""
    files = [results / f"{e}_{t}.md" for e in EXPERIMENTS for t in TASKS]
    parts = [section(f) for f in files if f.is_file()]
    return "\n\n".join([BEGIN, *parts, END])


def _seeds(seeds) -> str:
    seeds = sorted(seeds)
    return f"seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"


def _steps(steps) -> str:
    return "/".join(f"{s // 1000}k" if s % 1000 == 0 else str(s) for s in steps)


def progress_row(records: ExperimentRecords) -> tuple[str, str]:
    """(rows measured, rows missing) of one experiment's records: each row with the training
    seeds of its final-policy records and, when it has one, its step curve with the seeds scored
    at every step of it; missing: the grid's seeds a row of the experiment has no record at."""
    planned, curve = records.planned(), records.curve()
    measured, missing = [], []
    for row in ROWS[records.experiment]:
        title = ROW_TITLES.get(row.label, row.label)
        seeds = planned.get(row.label, {})
        if seeds:
            text = f"{title} ({_seeds(seeds)})"
            steps = curve.get(row.label, {})
            if len(steps) > 1:
                # The seeds scored at every step (the final step has every seed's run).
                curve_seeds = set.intersection(*(set(by_seed) for by_seed in steps.values()))
                text += f", its step curve at {_steps(steps)} ({_seeds(curve_seeds)})"
            measured.append(text)
        lacking = [s for s in GRID_SEEDS if s not in seeds]
        if lacking:
            missing.append(f"{title} ({_seeds(lacking)})")
    return "; ".join(measured) or "none", "; ".join(missing) or "none"


Records = dict[tuple[str, str], ExperimentRecords]


def load_records(results: Path, prefix: str = "") -> Records:
    """Every experiment's records found in ``results``, by (``prefix`` + experiment, task), read
    once."""
    out = {}
    for experiment in EXPERIMENTS:
        # The built-in tasks and any other simulator's (``recipes_drawer-open-v3.json``).
        for path in sorted(results.glob(f"{experiment}_*.json")):
            task = path.stem[len(experiment) + 1 :]
            if path == ExperimentRecords.path(results, experiment, task):
                out[prefix + experiment, task] = ExperimentRecords.load(path)
    return out


def load_all_records(results: Path) -> Records:
    """:func:`load_records` of ``results`` and of every folder below it, the experiment named by
    its folder: ``dev/masking`` (``results/dev``), ``dev/vib_beta_0.0001/overall``."""
    out = load_records(results)
    for folder in sorted(p for p in results.rglob("*") if p.is_dir()):
        out.update(load_records(folder, folder.relative_to(results).as_posix() + "/"))
    return out


def final_kl(records: Records, experiment: str, task: str, row: str, seed: int) -> float:
    """The mean ``loss_kl`` over the last quarter of a run's logged training curve (what the
    VIBs pass once training has settled), from its record."""
    rec = records.get((experiment, task))
    runs = [r for r in (rec.runs if rec else []) if (r.row, r.seed) == (row, seed) and r.training]
    curve = next((r.training.get("loss_kl") for r in runs if r.training.get("loss_kl")), None)
    if not curve:
        raise SystemExit(f"fact: no KL curve of {row!r} seed {seed} in {experiment} on {task}")
    last = curve[-1][0]
    tail = [value for step, value in curve if step >= 0.75 * last]
    return sum(tail) / len(tail)


def render_progress(records: Records) -> str:
    """The README's grid-progress region: one line per experiment and task with records."""
    lines = [
        "| experiment | task | rows measured (30 paired trials per variant and seed) "
        "| rows missing |",
        "|---|---|---|---|",
    ]
    for (experiment, task), rec in records.items():
        measured, missing = progress_row(rec)
        lines.append(f"| {experiment} | {task} | {measured} | {missing} |")
    return "\n".join([RUNS_BEGIN, "", *lines, "", RUNS_END])


def _shared_seeds(results, a: str, b: str) -> str:
    seeds = sorted(results.get(a, {}).keys() & results.get(b, {}).keys())
    return ", ".join(map(str, seeds)) or "-"


def render_claims(records: Records) -> str:
    """The README's claims region: the paper's claims, then the proposal against every row."""
    lines = [
        f"| claim (paper) | task | paper | ours {INTERVALS_HEADER} | pairs | seeds | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    planned = {key: rec.planned() for key, rec in records.items()}
    for claim in PAPER_CLAIMS:
        results = planned.get((claim.experiment, claim.task), {})
        v = judge(claim, results)
        paper = "-" if v.paper_difference is None else f"{v.paper_difference:+.1f}"
        verdict = v.verdict if v.verdict == NOT_RUN else f"**{v.verdict}**"
        seeds = _shared_seeds(results, claim.better, claim.worse) if v.pairs else "-"
        lines.append(
            f"| {claim.text} | {claim.task} | {paper} | {difference_cell(v)} | {v.pairs or '-'} "
            f"| {seeds} | {verdict} |"
        )
    parts = ["\n".join(lines)]
    for task in TASKS:
        variants: list[str] = []
        rows = []
        for experiment in EXPERIMENTS:
            if (experiment, task) not in records:
                continue
            variants = variants or list(records[experiment, task].variants)
            results = planned[experiment, task]
            proposal = PROPOSAL_ROWS[experiment]
            for rival, verdicts in proposal_differences(experiment, variants, results).items():
                cells = [
                    f"**{difference_cell(v)}**"
                    if v.verdict in (ABOVE, BELOW)
                    else difference_cell(v)
                    for v in verdicts
                ]
                seeds = _shared_seeds(results, proposal, rival)
                rows.append(
                    f"| {experiment} | {verdicts[0].text} | {seeds} | " + " | ".join(cells) + " |"
                )
        if rows:
            header = " | ".join(VARIANT_TITLES.get(v, v) for v in variants)
            parts.append(
                f"{task}: the proposal minus each other row, per variant (points, "
                f"{INTERVALS_HEADER}; bold: the seed-level interval excludes 0):\n\n"
                f"| experiment | difference | seeds | {header} |\n"
                + "|---|---|---|"
                + "---|" * len(variants)
                + "\n"
                + "\n".join(rows)
            )
    return "\n\n".join([CLAIMS_BEGIN, *parts, CLAIMS_END])


FACT = re.compile(r"<!-- fact:([^ ]+) -->(.*?)<!-- /fact -->", re.S)


def _pooled(records: Records, experiment: str, task: str, row: str) -> dict[int, EvalResult]:
    rec = records.get((experiment, task))
    by_seed = rec.planned().get(row, {}) if rec is not None else {}
    if not by_seed:
        raise SystemExit(f"fact: the records have no row {row!r} of {experiment} on {task}")
    return by_seed


def seed_spread(records: Records) -> tuple[float, str]:
    """The largest difference in points between two training seeds of one row on one variant
    of a built-in task, and where: ``(33.3, "viewpoints pick_bottle_from_shelf in_hand on ood_shelf")``."""
    best, where = 0.0, "-"
    for (experiment, task), rec in records.items():
        if task not in TASKS:  # the built-in benchmark's, not another simulator's
            continue
        for row, by_seed in rec.planned().items():
            for name in rec.variants:
                rates = [v.rate for res in by_seed.values() for v in res.variants if v.name == name]
                if len(rates) > 1 and 100 * (max(rates) - min(rates)) > best:
                    best = 100 * (max(rates) - min(rates))
                    where = f"{experiment} {task} {row} on {name}"
    return best, where


def fact(name: str, records: Records) -> str:
    """The value of fact ``name`` (module doc) drawn from ``records``.

    Raises:
        SystemExit: an unknown fact, or one that names what the records lack.
    """
    kind, *args = name.split(":")
    if kind == "rate" and len(args) in (4, 5):
        experiment, task, row, variant = args[:4]
        runs = _pooled(records, *args[:3])
        if len(args) == 5:  # one training seed's rate
            runs = {int(args[4]): runs[int(args[4])]} if int(args[4]) in runs else {}
        pooled = VariantResult.pooled(variant, runs.values())
        if not pooled.episodes:
            raise SystemExit(f"fact {name!r}: row {row!r} has no trial of {variant!r}")
        return f"{100 * pooled.rate:.1f}"
    if kind == "diff" and len(args) == 5:
        experiment, task, a, b, variant = args
        v = compare_rows(
            "", _pooled(records, experiment, task, a), _pooled(records, experiment, task, b),
            (variant,),
        )  # fmt: skip
        if v.difference is None:
            raise SystemExit(f"fact {name!r}: {a!r} and {b!r} share no trial of {variant!r}")
        return difference_cell(v)
    if kind == "seeds" and len(args) == 3:
        return ", ".join(map(str, sorted(_pooled(records, *args))))
    if kind == "file" and len(args) == 2:
        path, variant = args
        try:
            return f"{100 * EvalResult.load_json(Path(path)).variant(variant).rate:.1f}"
        except MmilError as exc:
            raise SystemExit(f"fact {name!r}: {exc}") from exc
    if kind == "spread" and not args:
        return f"{seed_spread(records)[0]:.1f}"
    if kind == "kl" and len(args) == 4:
        return f"{final_kl(records, *args[:3], int(args[3])):.3g}"
    raise SystemExit(
        f"unknown fact {name!r}; valid: rate:E:T:ROW:VARIANT[:SEED], diff:E:T:A:B:VARIANT, "
        "seeds:E:T:ROW, file:RESULTS.json:VARIANT, spread, kl:E:T:ROW:SEED"
    )


def fill_facts(readme: str, records: Records) -> str:
    """``readme`` with every fact's value recomputed from ``records``."""
    return FACT.sub(
        lambda m: f"<!-- fact:{m.group(1)} -->{fact(m.group(1), records)}<!-- /fact -->", readme
    )


def update(readme: str, region: str, begin: str = BEGIN, end_marker: str = END) -> str:
    """``readme`` with the text between its markers replaced by ``region``."""
    start, end = readme.find(begin), readme.find(end_marker)
    if start < 0 or end < start:
        raise SystemExit(f"the README has no {begin} ... {end_marker} region to fill")
    return readme[:start] + region + readme[end + len(end_marker) :]


#: The documents whose regions and facts are filled by default: the README's headline table and
#: the results document it links to (docs/LAB_NOTES.md holds dated single runs, not records).
DOCS: tuple[Path, ...] = (Path("README.md"), Path("docs/RESULTS.md"))


def refresh(text: str, results: Path, records: dict | None) -> tuple[str, dict | None]:
    """``text`` with its regions and facts recomputed; ``records`` are loaded on first need
    (and returned, so that several documents read them once)."""
    regions = (BEGIN, RUNS_BEGIN, CLAIMS_BEGIN)
    if not any(marker in text for marker in regions) and not FACT.search(text):
        raise SystemExit(f"the document has no {BEGIN} ... {END} region and no fact to fill")
    new = update(text, render(results)) if BEGIN in text else text
    if RUNS_BEGIN in new or CLAIMS_BEGIN in new or FACT.search(new):
        if records is None:
            # Facts may also name the records of a folder below results: "dev/NAME" (the
            # development trials), "dev/vib_beta_0.0001/overall" (a sweep's own folder).
            records = load_all_records(results)
        plain = {k: v for k, v in records.items() if "/" not in k[0]}
        if RUNS_BEGIN in new:
            new = update(new, render_progress(plain), RUNS_BEGIN, RUNS_END)
        if CLAIMS_BEGIN in new:
            new = update(new, render_claims(plain), CLAIMS_BEGIN, CLAIMS_END)
        new = fill_facts(new, records)
    return new, records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--doc",
        "--readme",
        dest="docs",
        type=Path,
        action="append",
        help=f"a document to fill (repeatable; default: {', '.join(map(str, DOCS))})",
    )
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--check", action="store_true", help="exit 1 if a document is stale")
    args = parser.parse_args(argv)
    records = None
    stale = []
    for doc in args.docs or DOCS:
        old = doc.read_text()
        try:
            new, records = refresh(old, args.results, records)
        except SystemExit as exc:
            raise SystemExit(f"{doc}: {exc}") from None
        if new == old:
            print(f"{doc}: up to date")
            continue
        stale.append(doc)
        if not args.check:
            atomic_write_text(doc, new)  # a crash leaves the old document whole
            print(f"{doc}: updated")
        else:
            print(f"{doc}: stale")
    return int(bool(stale) and args.check)


if __name__ == "__main__":
    sys.exit(main())
