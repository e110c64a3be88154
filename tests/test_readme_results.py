"""scripts/readme_results.py: the README shows the experiments' tables, copied from results/."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("readme_results", ROOT / "scripts/readme_results.py")
readme_results = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(readme_results)

PICK = "pick_bottle_from_shelf"
TABLE = "# regions: pick_bottle_from_shelf\n\n| method | ID |\n|---|---|\n| AM | 96.7 |\n\n## Claims\n\nnone\n"


def _setup(tmp_path: Path) -> tuple[Path, Path]:
    results = tmp_path / "results"
    results.mkdir()
    (results / "regions_pick_bottle_from_shelf.md").write_text(TABLE)
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:begin -->\nold\n<!-- results:end -->\nafter\n")
    return readme, results


def test_the_tables_are_copied_folded_between_the_markers(tmp_path):
    readme, results = _setup(tmp_path)
    args = ["--readme", str(readme), "--results", str(results)]
    assert readme_results.main([*args, "--check"]) == 1  # "old" is stale
    assert readme_results.main(args) == 0
    text = readme.read_text()
    assert text.startswith("intro\n<!-- results:begin -->\n\n<details>") and text.endswith(
        "after\n"
    )
    assert "<summary>regions: pick_bottle_from_shelf" in text and "| AM | 96.7 |" in text
    assert "#### Claims" in text and "old" not in text  # headings demoted below the README's
    assert readme_results.main([*args, "--check"]) == 0


def test_a_readme_without_the_markers_is_refused(tmp_path):
    readme, results = _setup(tmp_path)
    readme.write_text("no markers\n")
    with pytest.raises(SystemExit, match="results:begin"):
        readme_results.main(["--readme", str(readme), "--results", str(results)])


def test_the_committed_results_document_has_the_region():
    text = (ROOT / "docs/RESULTS.md").read_text()
    assert text.count(readme_results.BEGIN) == 1 and text.count(readme_results.END) == 1


def test_the_readme_is_short_with_the_install_command_on_its_first_screen():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200
    first_screen = "\n".join(lines[:40])
    assert 'pip install -e ".[dev]" && python -m mmil.train' in first_screen
    assert "python -m pytest" in first_screen


def _regions_records(results: Path) -> None:
    """Regions records on pick: AM at seeds 0 and 1 with a step curve at seed 0, AM + Aug at
    seed 0 with a step curve, Aug planned but never measured."""
    from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
    from mmil.experiments.records import ExperimentRecords, RunRecord

    def record(row: str, seed: int, step: int | None, weights_step: int) -> RunRecord:
        episodes = [EpisodeRecord(i, i, i < 2, 5) for i in range(4)]
        res = EvalResult(PICK, row, [VariantResult("id", episodes)], step=weights_step)
        return RunRecord(row, seed, "abc", f"{row}-s{seed}", 4, 0, res, step=step)

    rec = ExperimentRecords("regions", PICK, ["id"])
    rec.plan = [(row, seed, "abc") for row in ("am", "aug", "am+aug") for seed in (0, 1)]
    for r in (
        record("am", 0, None, 3000),
        record("am", 1, None, 3000),
        record("am", 0, 1000, 1000),  # a curve at seed 0 only
        record("am+aug", 0, None, 3000),
        record("am+aug", 0, 1000, 1000),
    ):
        rec.put(r)
    rec.save(results / f"regions_{PICK}.json")


def test_the_grid_progress_is_drawn_from_the_records(tmp_path):
    readme, results = _setup(tmp_path)
    _regions_records(results)
    readme.write_text(readme.read_text() + "<!-- runs:begin -->\nold\n<!-- runs:end -->\nend\n")
    args = ["--readme", str(readme), "--results", str(results)]
    assert readme_results.main([*args, "--check"]) == 1
    assert readme_results.main(args) == 0
    text = readme.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("| regions |"))
    measured, missing = line.split(" | ")[2:4]
    assert measured == (
        "AM (seeds 0, 1), its step curve at 1k/3k (seed 0); "
        "AM + Aug (proposal) (seed 0), its step curve at 1k/3k (seed 0)"
    )
    assert missing == (
        "AM (seeds 2, 3); Aug (seeds 0, 1, 2, 3); AM + Aug (proposal) (seeds 1, 2, 3) |"
    )
    assert "old" not in text and text.endswith("end\n")
    assert readme_results.main([*args, "--check"]) == 0
    # A new record lands: the README is stale until it is rendered again.
    from mmil.experiments.records import ExperimentRecords

    path = ExperimentRecords.path(results, "regions", PICK)
    rec = ExperimentRecords.load(path)
    rec.runs = [r for r in rec.runs if r.row != "am" or r.seed != 1]
    rec.save(path)
    assert readme_results.main([*args, "--check"]) == 1


def test_a_readme_without_the_progress_markers_keeps_only_the_tables(tmp_path):
    readme, results = _setup(tmp_path)
    _regions_records(results)
    assert readme_results.main(["--readme", str(readme), "--results", str(results)]) == 0
    assert "rows missing" not in readme.read_text()


def test_the_committed_results_document_has_the_progress_region():
    text = (ROOT / "docs/RESULTS.md").read_text()
    assert text.count(readme_results.RUNS_BEGIN) == 1 and text.count(readme_results.RUNS_END) == 1


def test_the_claims_are_judged_on_the_records(tmp_path):
    readme, results = _setup(tmp_path)
    _regions_records(results)
    readme.write_text(readme.read_text() + "<!-- claims:begin -->\nold\n<!-- claims:end -->\n")
    assert readme_results.main(["--readme", str(readme), "--results", str(results)]) == 0
    text = readme.read_text()
    rows = {ln.split(" | ")[0][2:]: ln for ln in text.splitlines() if ln.startswith("| ")}
    both_needed = rows["AM and Aug are both needed: AM + Aug beats AM on OOD-shelf"]
    assert "| - | - | - | not run |" in both_needed  # the records hold no OOD-shelf trial
    regions = [
        ln.rstrip(" |").split(" | ")[1:4]
        for ln in text.splitlines()
        if ln.startswith("| regions |")
    ]
    assert regions == [
        # At seed 0 both win trials 0 and 1 of 4: level; seed 1 of AM has no partner.
        ["AM + Aug (proposal) - AM", "0", "+0.0 [-46.2, +46.2]"],
        ["AM + Aug (proposal) - Aug", "-", "-"],  # Aug has no record
    ]
    assert "\nold\n" not in text


def test_facts_in_the_prose_are_recomputed_from_the_records_and_checked(tmp_path):
    readme, results = _setup(tmp_path)
    _regions_records(results)
    text = readme.read_text()
    readme.write_text(
        text + "AM scores <!-- fact:rate:regions:pick_bottle_from_shelf:am:id -->99<!-- /fact --> %"
        " at seeds <!-- fact:seeds:regions:pick_bottle_from_shelf:am --><!-- /fact -->.\n"
    )
    args = ["--readme", str(readme), "--results", str(results)]
    assert readme_results.main([*args, "--check"]) == 1  # 99 is not what the records say
    assert readme_results.main(args) == 0
    filled = readme.read_text()
    records = readme_results.load_records(results)
    rate = readme_results.fact("rate:regions:pick_bottle_from_shelf:am:id", records)
    assert f"-->{rate}<!--" in filled and "-->0, 1<!--" in filled
    assert readme_results.main([*args, "--check"]) == 0
    with pytest.raises(SystemExit, match="unknown fact"):
        readme_results.fact("rates:x", records)
    with pytest.raises(SystemExit, match="no row 'vib_h'"):
        readme_results.fact("rate:regions:pick_bottle_from_shelf:vib_h:id", records)


def test_a_rate_fact_of_one_training_seed_reads_that_seed_only(tmp_path):
    rr = readme_results
    records = rr.load_records(ROOT / "results")
    both = rr.fact("rate:regions:pick_bottle_from_shelf:am+aug:id", records)
    seed0 = rr.fact("rate:regions:pick_bottle_from_shelf:am+aug:id:0", records)
    seed1 = rr.fact("rate:regions:pick_bottle_from_shelf:am+aug:id:1", records)
    low, high = sorted((float(seed0), float(seed1)))
    assert low < high and low <= float(both) <= high
    with pytest.raises(SystemExit, match="has no trial"):
        rr.fact("rate:regions:pick_bottle_from_shelf:am+aug:id:99", records)


def test_a_sweep_folder_is_an_experiment_and_its_kl_fact_reads_the_last_quarter(tmp_path):
    from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
    from mmil.experiments.records import ExperimentRecords, RunRecord

    results = tmp_path / "results"
    (results / "dev" / "sweep").mkdir(parents=True)
    res = EvalResult(PICK, "vib_hf+aug", [VariantResult("id", [EpisodeRecord(0, 0, True, 5)])])
    curve = [[step, 8.0 if step < 300 else 2.0] for step in range(0, 401, 25)]
    run = RunRecord("vib_hf+aug", 0, "abc", "r", 1, 1000, res, training={"loss_kl": curve})
    rec = ExperimentRecords("overall", PICK, ["id"], plan=[("vib_hf+aug", 0, "abc")], runs=[run])
    rec.save(results / "dev" / "sweep" / f"overall_{PICK}.json")
    records = readme_results.load_all_records(results)
    assert ("dev/sweep/overall", PICK) in records
    assert readme_results.fact(f"kl:dev/sweep/overall:{PICK}:vib_hf+aug:0", records) == "2"
    assert readme_results.fact(f"rate:dev/sweep/overall:{PICK}:vib_hf+aug:id", records) == "100.0"
    with pytest.raises(SystemExit, match="no KL curve of 'vib_hf\\+aug' seed 1"):
        readme_results.fact(f"kl:dev/sweep/overall:{PICK}:vib_hf+aug:1", records)


def test_records_of_another_simulators_task_are_facts_too_but_not_the_benchmarks_spread(tmp_path):
    from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
    from mmil.experiments.records import ExperimentRecords, RunRecord

    results = tmp_path / "results"
    (results / "metaworld").mkdir(parents=True)
    task = "drawer-open-v3"
    runs = [
        RunRecord(
            "am+mask",
            seed,
            "abc",
            f"r{seed}",
            2,
            0,
            EvalResult(
                task,
                "am+mask",
                [VariantResult("id", [EpisodeRecord(i, i, i < wins, 5) for i in range(2)])],
            ),
        )  # fmt: skip
        for seed, wins in ((0, 2), (1, 0))
    ]
    plan = [("am+mask", 0, "abc"), ("am+mask", 1, "abc")]
    rec = ExperimentRecords("recipes", task, ["id"], plan=plan, runs=runs)
    rec.save(results / "metaworld" / f"recipes_{task}.json")
    records = readme_results.load_all_records(results)
    assert ("metaworld/recipes", task) in records
    assert readme_results.fact(f"rate:metaworld/recipes:{task}:am+mask:id:0", records) == "100.0"
    assert readme_results.fact(f"rate:metaworld/recipes:{task}:am+mask:id", records) == "50.0"
    # Its seeds differ by 100 points, but the spread fact speaks of the built-in tasks only.
    assert readme_results.seed_spread(records) == (0.0, "-")
