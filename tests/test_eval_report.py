"""Evaluation records, results.json round trip, Markdown tables, bar chart, paper numbers."""

from __future__ import annotations

import json

import pytest

from mmil.errors import CheckpointError
from mmil.evaluation.report import distance_table, markdown_report, results_table, write_report
from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
from mmil.evaluation.trial_seeds import trial_seed
from mmil.experiments.paper import PAPER_RESULTS, PICK, PLACE, paper_rate


def _variant(
    name: str, outcomes: list[bool], distances: list[float] | None = None
) -> VariantResult:
    distances = distances or [0.5] * len(outcomes)
    return VariantResult(
        name,
        [
            EpisodeRecord(i, 100 + i, ok, 10 + i, d, None if ok else "timeout")
            for i, (ok, d) in enumerate(zip(outcomes, distances))
        ],
    )


def test_variant_summary_counts_successes_and_lengths():
    v = _variant("id", [True, True, False, True])
    assert (v.episodes, v.successes, v.rate, v.mean_length) == (4, 3, 0.75, 11.5)
    lo, hi = v.interval
    assert lo < 0.75 < hi


def test_stratified_splits_at_threshold_inclusive_above():
    v = _variant("id", [True, False, True], [0.69, 0.7, 0.9])
    near, far = v.stratified(0.7)
    assert [r.trial for r in near.records] == [0]
    assert [r.trial for r in far.records] == [1, 2]


def test_results_json_round_trips_and_holds_the_documented_fields(tmp_path):
    res = EvalResult(PICK, "am+aug", [_variant("id", [True, False]), _variant("ood_shelf", [])])
    path = res.save_json(tmp_path / "results.json")
    data = json.loads(path.read_text())
    rec = data["variants"][0]
    assert {"name", "episodes", "successes", "rate", "interval", "mean_length", "records"} <= set(
        rec
    )
    assert set(rec["records"][1]) == {
        "trial",
        "seed",
        "success",
        "length",
        "initial_distance",
        "reason",
        "ik_clipped_steps",
    }
    assert rec["records"][1]["reason"] == "timeout"
    assert data["variants"][1]["rate"] is None  # empty variant: JSON null, not NaN
    back = EvalResult.load_json(path)
    assert back.variant("id").records == res.variant("id").records
    assert (data["noise"], back.noise) == ("episode", "episode")
    episode = EvalResult(PICK, "am", noise="shared").to_dict()
    assert EvalResult.from_dict(episode).noise == "shared"
    # Results written before the field existed drew their noise from one shared generator.
    episode = res.to_dict()
    del episode["noise"]
    assert EvalResult.from_dict(episode).noise == "shared"


def test_raises_if_results_file_is_not_json(tmp_path):
    bad = tmp_path / "results.json"
    bad.write_text("{nope")
    with pytest.raises(CheckpointError, match="results.json"):
        EvalResult.load_json(bad)


def test_unknown_variant_lookup_lists_the_available_ones():
    res = EvalResult(PICK, "am", [_variant("id", [True])])
    with pytest.raises(CheckpointError, match="Valid choices: id"):
        res.variant("ood_floor")


def test_table_has_method_row_and_one_column_per_variant():
    res = EvalResult(
        PICK,
        "original",
        [_variant("id", [True] * 13 + [False] * 2), _variant("ood_shelf", [False])],
    )
    table = results_table([res])
    header, _, row = table.strip().splitlines()
    assert "ID" in header and "OOD (shelf)" in header
    assert row.startswith("| Original | 86.7 [62.1, 96.3] (13/15) | 0.0 [0.0, 79.3] (0/1)")


def test_place_report_adds_the_distance_table_and_pick_does_not():
    place = EvalResult(PLACE, "am+aug", [_variant("id", [True, False], [0.5, 0.9])])
    assert "By initial robot-plate distance" in markdown_report([place])
    assert "By initial robot-plate distance" not in markdown_report(
        [EvalResult(PICK, "am", place.variants)]
    )
    row = distance_table([place], 0.7).strip().splitlines()[-1]
    assert "100.0" in row.split("|")[2] and "0.0" in row.split("|")[3]


def test_write_report_creates_json_markdown_and_png(tmp_path):
    paths = write_report(EvalResult(PLACE, "am", [_variant("id", [True, False])]), tmp_path)
    assert paths["chart"].read_bytes()[:4] == b"\x89PNG"
    assert "| AM |" in paths["markdown"].read_text()
    assert json.loads(paths["json"].read_text())["task"] == PLACE


def test_paper_numbers_match_the_reference_table():
    assert paper_rate("overall", "am+aug", PICK, "ood_shelf") == 100.0
    assert paper_rate("overall", "original", PLACE, "ood_floor") == 73.3
    assert paper_rate("regions", "aug", PLACE, "id") is None
    assert set(PAPER_RESULTS["overall"]) == {
        "original",
        "vib_h+aug",
        "vib_f+aug",
        "vib_hf+aug",
        "am+aug",
    }


def test_trial_seeds_differ_across_trials_variants_and_base_seeds():
    seeds = {trial_seed(s, v, i) for s in (0, 1) for v in ("id", "ood_floor") for i in range(15)}
    assert len(seeds) == 60
    assert trial_seed(0, "id", 3) == trial_seed(0, "id", 3)
