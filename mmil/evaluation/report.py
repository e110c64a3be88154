"""Human-readable evaluation output: Markdown tables in the paper's layout and a bar chart.

One row per method, one column per variant, each cell ``rate % [lo, hi]`` (Wilson 95 %). For a
task whose spec names ``distance_strata`` (``place_banana_on_plate``: robot-plate, 0.7 m, as the
paper does) a second table stratifies by the initial distance.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mmil.envs.task_spec import find_task

from .results import EvalResult, VariantResult

#: Display names of mmil's method labels (``EvalResult.method``, the experiments' row labels);
#: others show as they are.
METHOD_TITLES: dict[str, str] = {
    "original": "Original",
    "vib_h+aug": "VIB(z_h) + Aug",
    "vib_f+aug": "VIB(z_f) + Aug",
    "vib_hf+aug": "VIB(z_h) + VIB(z_f) + Aug",
    "am+aug": "AM + Aug",
    "am": "AM",
    "aug": "Aug",
    "in_hand": "o_h, o_p",
    "head": "o_f, o_p",
    "both": "o_h, o_f, o_p",
    "am+aug-masked": "AM + Aug, masked at test (tracked masks)",
    "am+mask": "AM + Mask (masked in training and test, tracked masks)",
    "am+mask-gt": "AM + Mask, simulator masks at test",
    "am+mask-rigid": "AM + Mask, rigid-part tracker at test (flow:rigid)",
    "am+mask+objmix": "AM + Mask + ObjMix (task pixels PixMixed in training too)",
}


def method_title(method: str) -> str:
    """The display name of a method label (:data:`METHOD_TITLES`, else the label)."""
    return METHOD_TITLES.get(method, method)


def variant_title(task: str, variant: str) -> str:
    """A variant's column title from its task's spec (the name for a task nobody registered)."""
    spec = find_task(task)
    return spec.variant_title(variant) if spec is not None else variant


#: The evaluation record in an output folder (``RUN_DIR/eval/`` by default).
RESULTS_FILE = "results.json"


def format_cell(result: VariantResult) -> str:
    """``"86.7 [62.1, 96.3] (13/15)"``: rate and Wilson interval in percent, then the counts."""
    if not result.episodes:
        return "-"
    lo, hi = result.interval
    return f"{100 * result.rate:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] ({result.successes}/{result.episodes})"


def _markdown(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def results_table(results: Sequence[EvalResult]) -> str:
    """Success-rate table, one row per result (method), columns = union of their variants."""
    variants: list[str] = []
    for res in results:
        variants += [v.name for v in res.variants if v.name not in variants]
    task = results[0].task if results else ""
    header = ["method", *(variant_title(task, v) for v in variants), "mean length"]
    rows = []
    for res in results:
        by_name = {v.name: v for v in res.variants}
        lengths = [r.length for v in res.variants for r in v.records]
        mean_len = f"{sum(lengths) / len(lengths):.1f}" if lengths else "-"
        cells = [format_cell(by_name[v]) if v in by_name else "-" for v in variants]
        rows.append([method_title(res.method), *cells, mean_len])
    return _markdown(header, rows)


def distance_table(results: Sequence[EvalResult], threshold: float) -> str:
    """Success pooled over each result's variants, split at ``threshold`` metres of initial
    distance (a task spec's ``distance_strata``)."""
    header = ["method", f"< {threshold} m", f">= {threshold} m"]
    rows = []
    for res in results:
        pooled = VariantResult("all", [r for v in res.variants for r in v.records])
        near, far = pooled.stratified(threshold)
        rows.append([method_title(res.method), format_cell(near), format_cell(far)])
    return _markdown(header, rows)


def markdown_report(results: Sequence[EvalResult]) -> str:
    """The full Markdown report: title, main table, and the distance table of a task whose spec
    names ``distance_strata``."""
    task = results[0].task if results else ""
    text = f"# Evaluation: {task}\n\nSuccess rate % [Wilson 95 % interval] (successes/episodes)\n\n"
    occluded = sorted({cam for res in results for cam in res.occluded})
    if occluded:
        text += (
            f"Occluded cameras: {', '.join(occluded)} (their images black before the policy "
            "read them, `--occlude`)\n\n"
        )
    overridden = [res.inference for res in results if res.inference]
    if overridden:
        settings = sorted({", ".join(f"{k} {v}" for k, v in o.items()) for o in overridden})
        text += f"Inference settings given at evaluation: {'; '.join(settings)}\n\n"
    text += results_table(results)
    spec = find_task(task)
    strata = spec.distance_strata if spec is not None else None
    if strata is not None:
        text += f"\n## By initial {strata.label} distance\n\n"
        text += distance_table(results, strata.threshold)
    failures: dict[str, int] = {}
    for res in results:
        for v in res.variants:
            for r in v.records:
                if r.reason is not None:
                    failures[r.reason] = failures.get(r.reason, 0) + 1
    if failures:
        text += (
            "\nFailure reasons: "
            + ", ".join(f"{k} {n}" for k, n in sorted(failures.items()))
            + "\n"
        )
    return text


def bar_chart(results: Sequence[EvalResult], path: Path) -> Path:
    """PNG bar chart of success rate per variant (groups) and method (bars), Wilson error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    variants: list[str] = []
    for res in results:
        variants += [v.name for v in res.variants if v.name not in variants]
    width = 0.8 / max(1, len(results))
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(variants) * max(1, len(results)) ** 0.5, 3.6))
    for i, res in enumerate(results):
        by_name = {v.name: v for v in res.variants}
        xs, rates, errs = [], [], [[], []]
        for j, name in enumerate(variants):
            v = by_name.get(name)
            if v is None or not v.episodes:
                continue
            lo, hi = v.interval
            xs.append(j - 0.4 + width * (i + 0.5))
            rates.append(100 * v.rate)
            errs[0].append(100 * (v.rate - lo))
            errs[1].append(100 * (hi - v.rate))
        ax.bar(xs, rates, width, yerr=errs, capsize=3, label=method_title(res.method))
    ax.set_xticks(range(len(variants)), [variant_title(results[0].task, v) for v in variants])
    ax.set_ylim(0, 105)
    ax.set_ylabel("success rate [%]")
    ax.set_title(results[0].task if results else "")
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_report(result: EvalResult, out_dir: Path) -> dict[str, Path]:
    """Write ``results.json``, ``results.md`` and ``results.png`` into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "results.md"
    md.write_text(markdown_report([result]))
    return {
        "json": result.save_json(out_dir / RESULTS_FILE),
        "markdown": md,
        "chart": bar_chart([result], out_dir / "results.png"),
    }
