"""``python -m mmil.compare``: two evaluations paired by trial, from any of the three sources."""

from __future__ import annotations

import json

import pytest

from mmil.compare import main
from mmil.errors import ConfigError
from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
from mmil.experiments.comparison import compare, load_seeds, load_side, markdown
from mmil.experiments.records import ExperimentRecords, RunRecord

PICK = "pick_bottle_from_shelf"


def _result(successes: dict[str, list[bool]], seed_offset: int = 0) -> EvalResult:
    variants = [
        VariantResult(
            name, [EpisodeRecord(i, 100 + i + seed_offset, ok, 30) for i, ok in enumerate(outcomes)]
        )
        for name, outcomes in successes.items()
    ]
    return EvalResult(PICK, "x", variants)


GOOD = {"id": [True] * 10, "ood_shelf": [True] * 9 + [False]}
BAD = {"id": [True] * 9 + [False], "ood_shelf": [False] * 10}


def test_rows_pair_trials_and_say_which_side_is_above():
    rows = compare(_result(GOOD), _result(BAD))
    assert [r.variant for r in rows] == ["id", "ood_shelf"]
    assert rows[0].verdict == "level" and rows[0].pairs == 10
    assert rows[1].difference == pytest.approx(0.9) and rows[1].verdict == "A above"
    assert compare(_result(BAD), _result(GOOD), ["ood_shelf"])[0].verdict == "B above"


def test_trials_from_other_seeds_are_refused():
    with pytest.raises(
        ConfigError, match="trial 0 of variant 'id' started from seed 100 in A and 105"
    ):
        compare(_result(GOOD), _result(BAD, seed_offset=5))


@pytest.mark.parametrize(
    ("other", "variants", "match"),
    [
        ({"ood_light": [True]}, None, "no variant is measured on both sides: A has id, ood_shelf"),
        (BAD, ["ood_colour"], "variant 'ood_colour' is not measured on both sides. Valid"),
    ],
)
def test_variants_that_do_not_pair_are_named(other, variants, match):
    with pytest.raises(ConfigError, match=match):
        compare(_result(GOOD), _result(other), variants)


def test_results_file_run_dir_and_records_row_are_all_accepted(tmp_path):
    (tmp_path / "run" / "eval").mkdir(parents=True)
    _result(GOOD).save_json(tmp_path / "run" / "eval" / "results.json")
    _result(BAD).save_json(tmp_path / "bad.json")
    records = ExperimentRecords(
        "regions", PICK, ["id", "ood_shelf"], plan=[("am", 0, "h"), ("am", 1, "h")]
    )
    records.put(RunRecord("am", 0, "h", "r0", 10, 0, _result(GOOD)))
    records.put(RunRecord("am", 1, "h", "r1", 10, 0, _result(BAD)))
    records.save(tmp_path / "regions.json")
    assert load_side(str(tmp_path / "run")).variants[1].successes == 9
    assert load_side(str(tmp_path / "bad.json")).variants[1].successes == 0
    assert load_side(f"{tmp_path / 'regions.json'}:am@1").variants[1].successes == 0
    with pytest.raises(ConfigError, match="row 'am' has seeds 0, 1; name one as am@SEED, or pool"):
        load_side(f"{tmp_path / 'regions.json'}:am")
    with pytest.raises(ConfigError, match="no measured row 'aug'. Measured rows: am"):
        load_side(f"{tmp_path / 'regions.json'}:aug")
    with pytest.raises(ConfigError, match="a folder without eval/results.json"):
        load_side(str(tmp_path))


def test_cli_prints_and_writes_the_table_and_exits_2_on_bad_input(tmp_path, capsys):
    _result(GOOD).save_json(tmp_path / "a.json")
    _result(BAD).save_json(tmp_path / "b.json")
    out = tmp_path / "cmp.md"
    args = [str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--names", "new", "old"]
    assert main([*args, "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed == out.read_text()
    assert "| ood_shelf | 90.0 [59.6, 98.2] (9/10) | 0.0 [0.0, 27.8] (0/10) | +90.0" in printed
    assert printed.rstrip().endswith("| 10 | 1 | new above |")
    assert main([str(tmp_path / "a.json"), str(tmp_path / "nope.json")]) == 2
    assert "names no results" in capsys.readouterr().err
    json.loads((tmp_path / "a.json").read_text())  # inputs untouched


def _records(path, rows):
    """An experiment's records with ``rows``: label -> training seed -> EvalResult."""
    plan = [(label, seed, "h") for label, seeds in rows.items() for seed in seeds]
    records = ExperimentRecords("regions", PICK, ["id", "ood_shelf"], plan=plan)
    for label, seeds in rows.items():
        for seed, result in seeds.items():
            records.put(RunRecord(label, seed, "h", f"{label}{seed}", 10, 0, result))
    records.save(path)
    return path


def test_all_seeds_pair_seed_by_seed_and_pool(tmp_path):
    # seed 0: A 10/10 and 9/10, B 9/10 and 0/10; seed 1 the other way round on the shelf.
    path = _records(
        tmp_path / "r.json",
        {
            "a": {0: _result(GOOD), 1: _result(BAD), 2: _result(GOOD)},
            "b": {0: _result(BAD), 1: _result(GOOD)},
        },
    )
    a, b = load_seeds(f"{path}:a@all"), load_seeds(f"{path}:b@all")
    assert list(a) == [0, 1, 2] and list(b) == [0, 1]
    shelf = compare(a, b, ["ood_shelf"])[0]
    # Seed 2 (A only) is left out; +9 and -9 discordant trials cancel over 20 pairs.
    assert shelf.pairs == 20 and shelf.difference == pytest.approx(0.0)
    assert (shelf.a.successes, shelf.a.episodes) == (9, 20) and shelf.verdict == "level"
    # Pooling pairs within a seed: pairing A's seed 0 with B's seed 1 would read +0.9 / -0.9.
    assert compare(a[0], b[0], ["ood_shelf"])[0].difference == pytest.approx(0.9)


def test_all_seeds_on_one_side_only_or_no_shared_seed_is_refused(tmp_path, capsys):
    path = _records(tmp_path / "r.json", {"a": {0: _result(GOOD)}, "b": {1: _result(BAD)}})
    with pytest.raises(ConfigError, match="share no training seed: A has 0, B has 1"):
        compare(load_seeds(f"{path}:a@all"), load_seeds(f"{path}:b@all"))
    with pytest.raises(ConfigError, match="pool both sides or name one seed on each"):
        compare(load_seeds(f"{path}:a@all"), _result(BAD))
    with pytest.raises(ConfigError, match="names one evaluation; the seeds of a row are ROW@all"):
        load_seeds(f"{path}:a@0")
    assert main([f"{path}:a@all", f"{path}:b@1"]) == 2
    assert "pool both sides" in capsys.readouterr().err


def test_cli_names_the_training_seeds_it_paired(tmp_path, capsys):
    path = _records(
        tmp_path / "r.json",
        {"a": {0: _result(GOOD), 1: _result(GOOD)}, "b": {0: _result(BAD)}},
    )
    assert main([f"{path}:a@all", f"{path}:b@all"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("Training seeds paired: 0 (left out: A 1).")
    assert "| ood_shelf | 90.0 [59.6, 98.2] (9/10) | 0.0 [0.0, 27.8] (0/10) | +90.0" in printed


def test_a_difference_one_training_seed_carries_is_level_at_the_seed_level(tmp_path):
    # Seed 0: A +90 points on the shelf; seed 1: the two are the same. Over the 20 pooled pairs
    # the trial-paired interval excludes 0, the spread between the two seeds does not.
    path = _records(
        tmp_path / "r.json",
        {"a": {0: _result(GOOD), 1: _result(BAD)}, "b": {0: _result(BAD), 1: _result(BAD)}},
    )
    shelf = compare(load_seeds(f"{path}:a@all"), load_seeds(f"{path}:b@all"), ["ood_shelf"])[0]
    assert shelf.seeds == 2 and shelf.low > 0
    assert shelf.seed_low <= 0 < shelf.seed_high and shelf.verdict == "level"
    text = markdown([shelf], ("a", "b"))
    assert "+45.0 [+" in text and "{" in text and "| 20 | 2 | level |" in text
