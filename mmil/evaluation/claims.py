"""The paper's claims as paired comparisons, judged on an experiment's own trials.

A claim says "row A beats row B" on some variants of a task (e.g. AM + Aug beats the original
diffusion policy on OOD-shelf by 100 points). Every run of an experiment is evaluated on the same
trial seeds, so trial ``i`` of A and of B start from the same state: the comparison pairs them
(per training seed, variant and trial) and reports the paired difference with its 95 % interval
(:func:`~mmil.evaluation.stats.paired_difference_interval`). The verdict:

- ``reproduced``: the interval lies above 0 (A is better, outside the noise);
- ``not reproduced``: the interval lies below half the paper's difference, i.e. at 95 % the
  effect is less than half as large as published (for a claim without a published number: the
  interval lies below 0);
- ``inconclusive``: neither (too few trials to tell);
- ``not run``: a row or variant of the claim has no results yet.

Besides the paper's claims (:data:`PAPER_CLAIMS`), :func:`goal_verdicts` checks the project's
goal on every variant the task has, the visual-shift suite included: out of distribution the
proposal beats the original policy (``overall``) or AM alone (``regions``) by a paired margin
outside the interval (``met``: the interval lies above 0), and in distribution it is within 5
points of the best row.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from mmil.errors import ConfigError, check_choice
from mmil.evaluation.paper import PAPER_RESULTS, PICK, PLACE, ROW_TITLES, VARIANT_TITLES
from mmil.evaluation.results import EvalResult, VariantResult
from mmil.evaluation.stats import paired_difference_interval

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
INCONCLUSIVE = "inconclusive"
NOT_RUN = "not run"
MET = "met"
NOT_MET = "not met"

#: The goal's tolerance in distribution: the proposal within this many points of the best row.
ID_TOLERANCE = 5.0


@dataclass(frozen=True)
class Claim:
    """``better`` beats ``worse`` on ``variants`` of ``task`` (trials pooled over the variants).

    Attributes:
        text: the claim in words, as a reader would quote it.
        experiment: the experiment whose rows it compares.
        task: the task.
        better: row label expected to win.
        worse: row label expected to lose.
        variants: variants pooled into the comparison.
    """

    text: str
    experiment: str
    task: str
    better: str
    worse: str
    variants: tuple[str, ...]

    @property
    def paper_difference(self) -> float | None:
        """The paper's difference in points (mean over ``variants``), ``None`` without numbers."""
        rows = PAPER_RESULTS.get(self.experiment, {})
        a = rows.get(self.better, {}).get(self.task, {})
        b = rows.get(self.worse, {}).get(self.task, {})
        if not all(v in a and v in b for v in self.variants):
            return None
        return sum(a[v] - b[v] for v in self.variants) / len(self.variants)


_PICK_PAPER = ("id", "ood_distractor", "ood_shelf")
_PLACE_PAPER = ("id", "ood_floor")

#: The paper's claims (its Tables I-III and their discussion), as paired comparisons.
PAPER_CLAIMS: tuple[Claim, ...] = (
    Claim(
        "AM + Aug beats the original DP on OOD-shelf (+100 points)",
        "overall",
        PICK,
        "am+aug",
        "original",
        ("ood_shelf",),
    ),
    Claim(
        "AM + Aug beats the original DP on OOD-distractor",
        "overall",
        PICK,
        "am+aug",
        "original",
        ("ood_distractor",),
    ),
    Claim(
        "AM + Aug beats the original DP on OOD-floor",
        "overall",
        PLACE,
        "am+aug",
        "original",
        ("ood_floor",),
    ),
    Claim(
        "VIB order on OOD-shelf: z_f beats z_h,z_f",
        "overall",
        PICK,
        "vib_f+aug",
        "vib_hf+aug",
        ("ood_shelf",),
    ),
    Claim(
        "VIB order on OOD-shelf: z_h,z_f beats z_h",
        "overall",
        PICK,
        "vib_hf+aug",
        "vib_h+aug",
        ("ood_shelf",),
    ),
    Claim(
        "AM + Aug beats the best VIB (z_f) on OOD-shelf",
        "overall",
        PICK,
        "am+aug",
        "vib_f+aug",
        ("ood_shelf",),
    ),
    Claim(
        "AM + Aug beats VIB(z_f) + Aug on place (ID and OOD-floor)",
        "overall",
        PLACE,
        "am+aug",
        "vib_f+aug",
        _PLACE_PAPER,
    ),
    Claim(
        "pick: both viewpoints beat the head view alone",
        "viewpoints",
        PICK,
        "both",
        "head",
        _PICK_PAPER,
    ),
    Claim(
        "pick: both viewpoints beat the in-hand view alone",
        "viewpoints",
        PICK,
        "both",
        "in_hand",
        _PICK_PAPER,
    ),
    Claim(
        "place: both viewpoints beat the in-hand view alone",
        "viewpoints",
        PLACE,
        "both",
        "in_hand",
        _PLACE_PAPER,
    ),
    Claim(
        "place: both viewpoints beat the head view alone",
        "viewpoints",
        PLACE,
        "both",
        "head",
        _PLACE_PAPER,
    ),
    Claim(
        "AM and Aug are both needed: AM + Aug beats AM on OOD-shelf",
        "regions",
        PICK,
        "am+aug",
        "am",
        ("ood_shelf",),
    ),
    Claim(
        "AM and Aug are both needed: AM + Aug beats Aug on OOD-shelf",
        "regions",
        PICK,
        "am+aug",
        "aug",
        ("ood_shelf",),
    ),
)


def claims_for(experiment: str, task: str) -> list[Claim]:
    """The paper's claims on ``experiment`` / ``task``."""
    return [c for c in PAPER_CLAIMS if c.experiment == experiment and c.task == task]


@dataclass(frozen=True)
class Verdict:
    """A claim or goal judged on measured trials; differences are fractions in [-1, 1].

    Attributes:
        text: what was claimed.
        verdict: one of ``reproduced``, ``not reproduced``, ``inconclusive``, ``met``,
            ``not met``, ``not run``.
        pairs: paired trials behind the difference (0 where it is not a paired comparison).
        difference: measured difference of the two rates.
        interval: its paired 95 % interval.
        paper_difference: the paper's difference in points, where it has one.
    """

    text: str
    verdict: str
    pairs: int = 0
    difference: float | None = None
    interval: tuple[float, float] | None = None
    paper_difference: float | None = None


def paired_counts(
    better: Mapping[int, EvalResult], worse: Mapping[int, EvalResult], variants: Sequence[str]
) -> tuple[int, int, int, int]:
    """(both, only better, only worse, neither) over trials paired by (training seed, variant,
    trial index); seeds, variants or trials one side lacks are left out."""
    counts = [0, 0, 0, 0]
    for seed, a in better.items():
        b = worse.get(seed)
        if b is None:
            continue
        for name in variants:
            va, vb = _variant(a, name), _variant(b, name)
            if va is None or vb is None:
                continue
            counts = [c + d for c, d in zip(counts, variant_pair_counts(va, vb))]
    return counts[0], counts[1], counts[2], counts[3]


def variant_pair_counts(a: VariantResult, b: VariantResult) -> tuple[int, int, int, int]:
    """(both, only a, only b, neither) over the trial indices both results hold.

    Raises:
        ConfigError: a trial index started from another seed on the two sides (the results
            were not evaluated with the same trial seed, so they do not pair).
    """
    other = {r.trial: r for r in b.records}
    counts = [0, 0, 0, 0]
    for record in a.records:
        twin = other.get(record.trial)
        if twin is None:
            continue
        if twin.seed != record.seed:
            raise ConfigError(
                f"trial {record.trial} of variant {a.name!r} started from seed {record.seed} in "
                f"A and {twin.seed} in B: not the same trials (evaluate both with the same --seed)"
            )
        counts[2 * (not record.success) + (not twin.success)] += 1
    return counts[0], counts[1], counts[2], counts[3]


def judge(claim: Claim, results: Mapping[str, Mapping[int, EvalResult]]) -> Verdict:
    """Judge ``claim`` on ``results`` (row label -> training seed -> evaluation result)."""
    counts = paired_counts(
        results.get(claim.better, {}), results.get(claim.worse, {}), claim.variants
    )
    if not sum(counts):
        return Verdict(claim.text, NOT_RUN, paper_difference=claim.paper_difference)
    diff, lo, hi = paired_difference_interval(*counts)
    paper = claim.paper_difference
    bar = 0.0 if paper is None else max(0.0, paper / 200)
    if lo > 0:
        verdict = REPRODUCED
    elif hi < bar:
        verdict = NOT_REPRODUCED
    else:
        verdict = INCONCLUSIVE
    return Verdict(claim.text, verdict, sum(counts), diff, (lo, hi), paper)


def goal_verdicts(
    experiment: str,
    task: str,
    variants: Sequence[str],
    results: Mapping[str, Mapping[int, EvalResult]],
) -> list[Verdict]:
    """The project's goal per variant (module doc); empty for experiments without a rival."""
    rival = {"overall": "original", "regions": "am"}.get(experiment)
    if rival is None:
        return []
    out = []
    proposal = results.get("am+aug", {})
    for name in variants:
        title = VARIANT_TITLES.get(name, name)
        if name == "id":
            pooled = {
                label: VariantResult.pooled(name, runs.values()) for label, runs in results.items()
            }
            rates = {k: v.rate for k, v in pooled.items() if v.episodes}
            text = f"AM + Aug within {ID_TOLERANCE:.0f} points of the best row on {title}"
            if "am+aug" not in rates or len(rates) < 2:
                out.append(Verdict(text, NOT_RUN))
                continue
            best = max(v for k, v in rates.items() if k != "am+aug")
            gap = rates["am+aug"] - best
            verdict = MET if 100 * gap >= -ID_TOLERANCE else NOT_MET
            out.append(Verdict(text, verdict, difference=gap))
            continue
        text = f"AM + Aug above {ROW_TITLES[rival]} on {title}, outside the interval"
        counts = paired_counts(proposal, results.get(rival, {}), (name,))
        if not sum(counts):
            out.append(Verdict(text, NOT_RUN))
            continue
        diff, lo, hi = paired_difference_interval(*counts)
        out.append(Verdict(text, MET if lo > 0 else NOT_MET, sum(counts), diff, (lo, hi)))
    return out


#: Each experiment's proposal: the row the others are baselines or ablations of.
PROPOSAL_ROWS: dict[str, str] = {
    "overall": "am+aug",
    "viewpoints": "both",
    "regions": "am+aug",
    # Beyond the paper: the candidate recipe, trained and evaluated on masked backgrounds.
    "masking": "am+mask",
}

ABOVE, BELOW, LEVEL = "above", "below", "level"


def proposal_differences(
    experiment: str,
    variants: Sequence[str],
    results: Mapping[str, Mapping[int, EvalResult]],
) -> dict[str, list[Verdict]]:
    """The proposal against every other row of ``experiment``, one variant at a time: rival row
    label -> one :class:`Verdict` per variant, ``above`` / ``below`` when the paired interval
    lies above / below 0, else ``level`` (``not run`` where a side has no trial of it).

    Raises:
        ConfigError: ``experiment`` is not one of :data:`PROPOSAL_ROWS`.
    """
    check_choice("experiment", experiment, PROPOSAL_ROWS)
    proposal = PROPOSAL_ROWS[experiment]
    out: dict[str, list[Verdict]] = {}
    for rival, runs in results.items():
        if rival == proposal:
            continue
        text = f"{ROW_TITLES.get(proposal, proposal)} - {ROW_TITLES.get(rival, rival)}"
        verdicts = []
        for name in variants:
            counts = paired_counts(results.get(proposal, {}), runs, (name,))
            if not sum(counts):
                verdicts.append(Verdict(text, NOT_RUN))
                continue
            diff, lo, hi = paired_difference_interval(*counts)
            verdict = ABOVE if lo > 0 else BELOW if hi < 0 else LEVEL
            verdicts.append(Verdict(text, verdict, sum(counts), diff, (lo, hi)))
        out[rival] = verdicts
    return out


def difference_cell(v: Verdict) -> str:
    """``v``'s difference in points with its paired interval (``+81.7 [+68.0, +90.1]``); the
    difference alone where it has no interval, ``-`` where it has none."""
    if v.difference is None:
        return "-"
    if v.interval is None:
        return f"{100 * v.difference:+.1f}"
    lo, hi = v.interval
    return f"{100 * v.difference:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}]"


def claims_table(verdicts: Sequence[Verdict]) -> str:
    """Markdown table of verdicts: paper's difference, ours with its paired interval, verdict."""
    lines = [
        "| claim | paper (points) | ours (points) [95 % paired interval] | pairs | verdict |",
        "|---|---|---|---|---|",
    ]
    for v in verdicts:
        paper = v.paper_difference
        paper_cell = "-" if paper is None else f"{paper:+.1f}"
        ours = difference_cell(v)
        pairs = str(v.pairs) if v.pairs else "-"
        lines.append(f"| {v.text} | {paper_cell} | {ours} | {pairs} | {v.verdict} |")
    return "\n".join(lines) + "\n"


def _variant(result: EvalResult, name: str) -> VariantResult | None:
    return next((v for v in result.variants if v.name == name), None)
