"""Experiment orchestration: run planning and reuse, paired evaluation seeds, comparison tables."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from mmil.config.identity import run_identity
from mmil.config.layout import checkpoint_name
from mmil.errors import ConfigError, UnknownVariantError
from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
from mmil.experiment import (
    ROWS,
    comparison_table,
    main,
    plan_runs,
    run_experiment,
)
from mmil.experiments.plan import is_finished
from mmil.experiments.records import ExperimentRecords

PICK = "pick_bottle_from_shelf"
PLACE = "place_banana_on_plate"


class FakeTrainer:
    """Records the configs it is asked to train and leaves a finished run behind."""

    def __init__(self):
        self.configs = []

    def __call__(self, config):
        self.configs.append(config)
        from pathlib import Path

        from mmil.config.layout import checkpoint_name

        run = Path(config.run_dir)
        (run / "checkpoints").mkdir(parents=True, exist_ok=True)
        (run / "checkpoints" / checkpoint_name(config.steps)).write_bytes(b"final")
        return run


class FakeEvaluator:
    """Success pattern depends on the run's seed, so means and spreads are predictable."""

    def __init__(self):
        self.calls = []

    def __call__(self, checkpoint, **kwargs):
        self.calls.append((checkpoint, kwargs))
        seed = int(str(checkpoint).split("-s")[-1].split("-")[0])
        variants = []
        for v in kwargs["variants"]:
            records = [EpisodeRecord(i, i, i < 2 + seed, 5, 0.5 + 0.2 * i) for i in range(4)]
            variants.append(VariantResult(v, records))
        return EvalResult(kwargs.get("task", PICK), "x", variants)


def test_same_config_maps_to_the_same_run_dir_and_rows_differ(tmp_path):
    a = plan_runs("overall", PICK, "smoke", [0, 1], tmp_path, {})
    b = plan_runs("overall", PICK, "smoke", [0, 1], tmp_path, {})
    assert [c.run_dir for _, _, c in a] == [c.run_dir for _, _, c in b]
    assert len({c.run_dir for _, _, c in a}) == 10
    assert [(r.label, s) for r, s, _ in a[:2]] == [("original", 0), ("original", 1)]
    changed = plan_runs("overall", PICK, "smoke", [0], tmp_path, {"steps": 7})
    assert changed[0][2].run_dir != a[0][2].run_dir
    assert all(not c.final_eval for _, _, c in a)


def test_rows_encode_method_aug_and_views():
    overall = {r.label: (r.method, r.aug) for r in ROWS["overall"]}
    assert overall["original"] == ("original", "none") and overall["vib_hf+aug"] == (
        "vib_hf",
        "fractal",
    )
    assert [r.views for r in ROWS["viewpoints"]] == [("in_hand",), ("head",), ("head", "in_hand")]
    assert {r.label: (r.method, r.aug) for r in ROWS["regions"]} == {
        "am": ("am", "none"),
        "aug": ("original", "fractal"),
        "am+aug": ("am", "fractal"),
    }


def test_trains_missing_runs_reuses_finished_ones_and_evaluates_all_with_one_seed(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    kwargs = dict(
        preset="smoke",
        seeds=[0, 1],
        episodes=4,
        runs_dir=tmp_path,
        train_fn=trainer,
        eval_fn=evaluator,
        eval_seed=5,
    )
    results = run_experiment("regions", PICK, **kwargs)
    assert len(trainer.configs) == 6
    assert {c.seed for c in trainer.configs} == {0, 1}
    assert all(kw["seed"] == 5 and kw["episodes"] == 4 for _, kw in evaluator.calls)
    assert set(results) == {"am", "aug", "am+aug"} and all(len(r) == 2 for r in results.values())
    run_experiment("regions", PICK, **kwargs)
    assert len(trainer.configs) == 6  # nothing trained the second time
    text = (tmp_path / f"regions_{PICK}.md").read_text()
    # seed 0 -> 2/4, seed 1 -> 3/4: mean 62.5, sample std 17.7, pooled 5/8 in Wilson
    # [30.6, 86.3]; paper AM ID = 100.0 (15/15)
    assert "| AM | 2 | 62.5 ± 17.7 [30.6, 86.3] | 100.0 [79.6, 100.0] |" in text
    assert (tmp_path / f"regions_{PICK}.json").is_file()


def test_place_comparison_adds_the_distance_strata_with_paper_numbers():
    res = FakeEvaluator()("r-s0-x", variants=["id", "ood_floor"])
    text = comparison_table("viewpoints", PLACE, ["id", "ood_floor"], {"both": {0: res}})
    assert "< 0.7 m (ours)" in text
    # Pooled over both variants: near (< 0.7 m) trial 0, 2/2; far trials 1-3, 2/6 (Wilson
    # [34.2, 100] and [9.7, 70.0]). Paper: 100.0 / 85.7.
    assert (
        "| o_h, o_f, o_p (proposal) | 100.0 [34.2, 100.0] | 100.0 | 33.3 [9.7, 70.0] | 85.7 |"
        in text
    )


def test_dry_run_trains_nothing(tmp_path, capsys):
    trainer = FakeTrainer()
    assert (
        main(
            [
                "overall",
                "--task",
                PICK,
                "--preset",
                "smoke",
                "--runs-dir",
                str(tmp_path),
                "--dry-run",
            ],
            train_fn=trainer,
        )
        == 0
    )
    assert trainer.configs == []
    assert capsys.readouterr().out.count("[train]") == 5


def test_raises_if_experiment_or_variant_is_unknown(tmp_path):
    with pytest.raises(ConfigError, match="Valid choices: overall, viewpoints, regions"):
        plan_runs("ablation", PICK, "smoke", [0], tmp_path, {})
    with pytest.raises(UnknownVariantError, match="Valid choices: id, ood_floor"):
        run_experiment("overall", PLACE, variants=["ood_shelf"], runs_dir=tmp_path, dry_run=True)


def test_cli_reports_bad_training_field(tmp_path, capsys):
    code = main(
        [
            "overall",
            "--task",
            PICK,
            "--preset",
            "smoke",
            "--runs-dir",
            str(tmp_path),
            "--set",
            "colour=red",
            "--dry-run",
        ]
    )
    assert code == 2
    assert "colour" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "match"),
    [
        (["--set", "steps=abc"], "TrainConfig.steps must be an int, got 'abc'"),
        (["--set", "lr=nan"], "TrainConfig.lr must be a finite float"),
        (["--seeds", "0,x"], "--seeds expects comma-separated integers such as 0,1,2, got '0,x'"),
        (["--runs-dir", "/proc/mmil-runs"], "--runs-dir '/proc/mmil-runs' cannot be created"),
    ],
)
def test_cli_refuses_bad_values_before_training_anything(tmp_path, capsys, flags, match):
    trainer = FakeTrainer()
    args = ["overall", "--task", PICK, "--preset", "smoke", "--runs-dir", str(tmp_path)]
    assert main([*args, *flags], train_fn=trainer) == 2
    out = capsys.readouterr()
    assert match in out.err and not out.out
    assert trainer.configs == []


def test_default_train_resumes_a_run_that_was_stopped(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from mmil.config.layout import checkpoint_name
    from mmil.experiment import default_train
    from mmil.trainers import run as run_module

    calls = []
    monkeypatch.setattr(
        run_module,
        "train",
        lambda cfg=None, **kw: calls.append((cfg, kw)) or SimpleNamespace(run_dir=tmp_path),
    )
    (_, _, cfg), *_ = plan_runs("regions", PICK, "smoke", [0], tmp_path, {})
    default_train(cfg)
    assert calls[-1] == (cfg, {})  # a fresh run
    (Path(cfg.run_dir) / "checkpoints").mkdir(parents=True)
    (Path(cfg.run_dir) / "checkpoints" / checkpoint_name(2)).write_bytes(b"")
    default_train(cfg)
    config, kwargs = calls[-1]
    assert config is None and kwargs["resume"] == Path(cfg.run_dir)
    assert kwargs["resume_overrides"]["steps"] == cfg.steps


def _kwargs(tmp_path, trainer, evaluator, **extra):
    return {
        "preset": "smoke",
        "seeds": [0],
        "episodes": 4,
        "runs_dir": tmp_path / "runs",
        "out": tmp_path / "results",
        "train_fn": trainer,
        "eval_fn": evaluator,
        **extra,
    }


def test_records_in_out_are_reused_even_without_the_run_dirs(tmp_path):
    import shutil

    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator))
    assert len(trainer.configs) == 3 and len(evaluator.calls) == 3
    shutil.rmtree(tmp_path / "runs")  # a new sitting: checkpoints gone, results/ committed
    again = run_experiment("regions", PICK, **_kwargs(tmp_path, FakeTrainer(), FakeEvaluator()))
    assert again["am"][0].variant("id").successes == 2
    trainer2, evaluator2 = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer2, evaluator2))
    assert trainer2.configs == [] and evaluator2.calls == []
    # Another protocol (more trials) is a new measurement of the same runs.
    run_experiment("regions", PICK, **{**_kwargs(tmp_path, trainer2, evaluator2), "episodes": 6})
    assert len(trainer2.configs) == 3 and len(evaluator2.calls) == 3


def test_only_variants_without_a_record_are_evaluated(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"]))
    evaluator.calls.clear()
    results = run_experiment(
        "regions", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id", "ood_shelf"])
    )
    assert len(trainer.configs) == 3
    assert all(kw["variants"] == ["ood_shelf"] for _, kw in evaluator.calls)
    assert [v.name for v in results["am+aug"][0].variants] == ["id", "ood_shelf"]


def test_the_trainers_own_final_evaluation_is_reused_when_its_protocol_matches(tmp_path):
    from mmil.config.train_config import TrainConfig

    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    plan = plan_runs("regions", PICK, "smoke", [0], tmp_path / "runs", {})
    steps = TrainConfig.preset("smoke").steps
    for row, _, cfg in plan:
        trainer(cfg)
        records = [EpisodeRecord(i, i, row.label == "am", 5) for i in range(4)]
        EvalResult(PICK, row.label, [VariantResult("id", records)], seed=0, step=steps).save_json(
            Path(cfg.run_dir) / "eval" / "results.json"
        )
    results = run_experiment(
        "regions", PICK, **_kwargs(tmp_path, FakeTrainer(), evaluator, variants=["id", "ood_shelf"])
    )
    assert all(kw["variants"] == ["ood_shelf"] for _, kw in evaluator.calls)
    assert results["am"][0].variant("id").successes == 4
    assert results["am+aug"][0].variant("id").successes == 0
    evaluator.calls.clear()
    only_own = run_experiment(
        "regions", PICK, **{**_kwargs(tmp_path, FakeTrainer(), evaluator, variants=["id"]),
                            "out": tmp_path / "own"}
    )  # fmt: skip
    assert evaluator.calls == []
    assert only_own["am"][0].step == steps  # the trainer's own result keeps its step


def test_render_redraws_from_the_records_alone_and_says_when_there_are_none(tmp_path, capsys):
    run_experiment("regions", PICK, **_kwargs(tmp_path, FakeTrainer(), FakeEvaluator()))
    md = tmp_path / "results" / f"regions_{PICK}.md"
    before = md.read_text()
    md.unlink()
    (tmp_path / "results" / f"regions_{PICK}.png").unlink()
    argv = ["regions", "--task", PICK, "--out", str(tmp_path / "results"), "--render"]
    assert main(argv) == 0
    assert md.read_text() == before
    assert (tmp_path / "results" / f"regions_{PICK}.png").is_file()
    capsys.readouterr()
    assert main(["overall", "--task", PICK, "--out", str(tmp_path / "results"), "--render"]) == 2
    assert "no records to render" in capsys.readouterr().err


def test_rows_limit_what_is_trained_and_a_bad_row_is_named(tmp_path):
    trainer = FakeTrainer()
    results = run_experiment(
        "regions", PICK, **_kwargs(tmp_path, trainer, FakeEvaluator(), rows=["am+aug"])
    )
    assert [c.method for c in trainer.configs] == ["am"] and trainer.configs[0].aug == "fractal"
    assert results["am"] == {} and 0 in results["am+aug"]
    with pytest.raises(ConfigError, match="'dp'.*am, aug, am\\+aug"):
        run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, FakeEvaluator(), rows=["dp"]))


class CheckpointingTrainer(FakeTrainer):
    """Also leaves the intermediate checkpoints a real run with ``keep_checkpoints`` keeps."""

    def __call__(self, config):
        from mmil.config.layout import checkpoint_name

        run = super().__call__(config)
        kept = range(config.checkpoint_every, config.steps, config.checkpoint_every)
        for step in (
            list(kept)[-config.keep_checkpoints + 1 :] if config.keep_checkpoints > 1 else []
        ):
            (run / "checkpoints" / checkpoint_name(step)).write_bytes(b"mid")
        return run


def test_curve_steps_score_kept_checkpoints_on_the_same_trials(tmp_path):
    trainer, evaluator = CheckpointingTrainer(), FakeEvaluator()

    def run():
        run_experiment(
            "regions", PICK, preset="smoke", seeds=[0], episodes=4, runs_dir=tmp_path / "runs",
            out=tmp_path / "o", train_fn=trainer, eval_fn=evaluator, rows=["am"],
            variants=["id"], overrides={"steps": 6}, curve_steps=[2, 4],
        )  # fmt: skip

    run()
    assert trainer.configs[0].keep_checkpoints >= 4  # every checkpoint kept for the curve
    steps = [kw.get("step") for _, kw in evaluator.calls]
    assert steps == [None, 2, 4]
    assert all(kw["seed"] == 0 for _, kw in evaluator.calls)
    text = (tmp_path / "o" / f"regions_{PICK}.md").read_text()
    assert "## Success against training steps" in text
    assert "| AM | 2 | 0 | 50.0 [15.0, 85.0] |" in text
    assert (tmp_path / "o" / f"regions_{PICK}_steps.png").is_file()
    evaluator.calls.clear()
    run()
    assert evaluator.calls == []  # every point found in the records


def test_a_curve_step_that_is_no_checkpoint_is_refused_before_training(tmp_path):
    trainer = FakeTrainer()
    with pytest.raises(ConfigError, match="curve step 3 .*checkpoint_every=2"):
        run_experiment(
            "regions", PICK, **_kwargs(tmp_path, trainer, FakeEvaluator()), curve_steps=[3]
        )
    assert trainer.configs == []


def test_a_field_added_later_keeps_old_identities_at_its_neutral_value(monkeypatch):
    import mmil.config.identity as experiment
    from mmil.config.train_config import TrainConfig

    cfg = TrainConfig.preset("smoke", aug_p=0.5)
    before = experiment.run_identity(cfg)
    monkeypatch.setattr(experiment, "NEUTRAL_VALUES", {"aug_p": 0.5})
    assert experiment.run_identity(cfg) != before  # the field left the hash
    assert experiment.run_identity(
        TrainConfig.preset("smoke", aug_p=0.7)
    ) != experiment.run_identity(cfg)
    assert experiment.run_identity(
        TrainConfig.preset("smoke", keep_checkpoints=9)
    ) == experiment.run_identity(TrainConfig.preset("smoke"))


@pytest.mark.parametrize(
    ("preset", "fields", "identity"),
    [
        # Fractal PixMix by name: it was the default when these records were made.
        ("cpu", {"aug": "fractal"}, "a904c1a033"),
        ("cpu", {"task": "place_banana_on_plate", "aug": "none"}, "b6baa990ff"),
        ("smoke", {"aug": "fractal"}, "24a957578d"),
        ("paper", {"method": "original", "views": ("head",), "aug": "fractal"}, "b8b62ef55f"),
    ],
)
def test_run_identity_keeps_the_hashes_the_committed_records_are_keyed_by(preset, fields, identity):
    # Computed at 52ad300, before the run-directory and config modules moved: records under
    # results/ are keyed by these hashes, so a refactoring must not change them.
    from mmil.config.identity import run_identity
    from mmil.config.train_config import TrainConfig

    assert run_identity(TrainConfig.preset(preset, **fields)) == identity


def test_set_reaches_the_nested_policy_and_a_policy_change_changes_the_identity():
    from mmil.experiment import _parse_set

    overrides = _parse_set(["policy.num_inference_steps=2", "n_demos=1"])
    assert overrides == {"policy": {"num_inference_steps": 2}, "n_demos": 1}
    ((_, _, changed),) = plan_runs("regions", PICK, "smoke", [0], Path("r"), overrides)[:1]
    ((_, _, plain),) = plan_runs("regions", PICK, "smoke", [0], Path("r"), {"n_demos": 1})[:1]
    assert changed.policy.num_inference_steps == 2
    assert run_identity(changed) != run_identity(plain)
    # The preset's own value is no change: the run keeps its name.
    ((_, _, same),) = plan_runs(
        "regions", PICK, "smoke", [0], Path("r"), _parse_set(["policy.horizon=8", "n_demos=1"])
    )[:1]
    assert same.run_dir == plain.run_dir


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("policy.horizonz=8", r"unknown PolicyConfig fields \['horizonz'\]"),
        ("train.policy.horizon=8", "a field is FIELD or policy.FIELD"),
    ],
)
def test_set_refuses_what_names_no_field(tmp_path, capsys, item, match):
    trainer = FakeTrainer()
    args = ["overall", "--task", PICK, "--preset", "smoke", "--runs-dir", str(tmp_path)]
    assert main([*args, "--set", item, "--dry-run"], train_fn=trainer) == 2
    assert re.search(match, capsys.readouterr().err) and trainer.configs == []


def test_flags_naming_a_training_field_carry_its_docs(capsys):
    from mmil.config.train_config import TrainConfig
    from mmil.core.flags import field_docs

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    docs = field_docs(TrainConfig)
    assert all(docs[name] in text for name in ("steps", "device", "eval_seed", "preset_name"))


def test_a_row_of_the_same_config_reuses_the_run_another_row_finished(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    kwargs = dict(
        preset="smoke", episodes=4, runs_dir=tmp_path, train_fn=trainer, eval_fn=evaluator
    )
    run_experiment("regions", PICK, rows=["am+aug"], **kwargs)
    (am_aug,) = [Path(c.run_dir) for c in trainer.configs]
    run_experiment("viewpoints", PICK, **kwargs)
    # viewpoints' 'both' is regions' 'am+aug' (same identity): only the one-camera rows train.
    assert [c.views for c in trainer.configs[1:]] == [("in_hand",), ("head",)]
    both = {
        row.label: cfg for row, _, cfg in plan_runs("viewpoints", PICK, "smoke", [0], tmp_path, {})
    }
    assert Path(both["both"].run_dir) == am_aug
    # A stopped twin is borrowed too (the trainer resumes it from its last checkpoint) ...
    final = sorted((am_aug / "checkpoints").glob("step_*.pt"))[-1]
    final.rename(final.with_name(checkpoint_name(1)))
    stopped = plan_runs("viewpoints", PICK, "smoke", [0], tmp_path, {})
    assert not is_finished(am_aug, stopped[2][2].steps) and Path(stopped[2][2].run_dir) == am_aug
    # ... but not one without a checkpoint: the row trains under its own name.
    (am_aug / "checkpoints").rename(am_aug / "moved")
    again = plan_runs("viewpoints", PICK, "smoke", [0], tmp_path, {})
    assert Path(again[2][2].run_dir).name.startswith(f"{PICK}-both-s0-")


def test_of_two_stopped_twins_the_one_furthest_on_is_resumed(tmp_path):
    cfg = plan_runs("viewpoints", PICK, "smoke", [0], tmp_path, {})[2][2]
    identity = run_identity(cfg)
    for row, step in (("am_aug", 2), ("both", 1)):
        folder = tmp_path / f"{PICK}-{row}-s0-{identity}" / "checkpoints"
        folder.mkdir(parents=True)
        (folder / checkpoint_name(step)).write_bytes(b"")
    again = plan_runs("viewpoints", PICK, "smoke", [0], tmp_path, {})
    assert Path(again[2][2].run_dir).name == f"{PICK}-am_aug-s0-{identity}"


def test_augmentation_overrides_leave_the_rows_without_augmentation_as_they_are(tmp_path):
    plain = {r.label: c for r, _, c in plan_runs("regions", PICK, "smoke", [0], tmp_path, {})}
    shifted = plan_runs("regions", PICK, "smoke", [0], tmp_path, {"aug_colour_p": 0.5, "lr": 2e-4})
    by_label = {r.label: c for r, _, c in shifted}
    assert by_label["am"].aug_colour_p == 0.0 and by_label["am"].lr == 2e-4
    assert by_label["am+aug"].aug_colour_p == 0.5 and by_label["aug"].aug_colour_p == 0.5
    only_aug = plan_runs("regions", PICK, "smoke", [0], tmp_path, {"aug_colour_p": 0.5})
    am = {r.label: c for r, _, c in only_aug}["am"]
    assert am.run_dir == plain["am"].run_dir  # the same run: trained once, reused
    assert {r.label: c for r, _, c in only_aug}["am+aug"].run_dir != plain["am+aug"].run_dir


def test_vib_overrides_apply_to_the_vib_rows_only(tmp_path):
    plain = {r.label: c for r, _, c in plan_runs("overall", PICK, "smoke", [0], tmp_path, {})}
    warm = plan_runs("overall", PICK, "smoke", [0], tmp_path, {"vib_warmup": 100})
    by_label = {r.label: c for r, _, c in warm}
    for label in ("vib_h+aug", "vib_f+aug", "vib_hf+aug"):
        assert by_label[label].vib_warmup == 100
        assert by_label[label].run_dir != plain[label].run_dir
    for label in ("original", "am+aug"):
        assert by_label[label].vib_warmup == 0
        assert by_label[label].run_dir == plain[label].run_dir


class RowWhileTraining(FakeTrainer):
    """While it 'trains' row am+aug, another experiment process finishes row am."""

    def __init__(self, tmp_path):
        super().__init__()
        self.tmp_path = tmp_path

    def __call__(self, config):
        if config.aug == "fractal" and config.method == "am":
            run_experiment(
                "regions",
                PICK,
                **_kwargs(self.tmp_path, FakeTrainer(), FakeEvaluator(), rows=["am"]),
            )
        return super().__call__(config)


def test_two_experiments_writing_the_same_records_keep_each_others_rows(tmp_path):
    from mmil.experiments.records import ExperimentRecords

    run_experiment(
        "regions",
        PICK,
        **_kwargs(tmp_path, RowWhileTraining(tmp_path), FakeEvaluator(), rows=["am+aug"]),
    )
    path = ExperimentRecords.path(tmp_path / "results", "regions", PICK)
    rows = sorted(r.row for r in ExperimentRecords.load(path).runs)
    # The first process loaded the records before the second wrote row am; it keeps that row.
    assert rows == ["am", "am+aug"]
    assert (tmp_path / "results" / ".lock").read_text().strip().isdigit()  # names its holder


def test_masking_rows_evaluate_one_run_with_other_test_time_masks_apart(tmp_path):
    from mmil.config.train_config import TrainConfig

    plan = plan_runs("masking", PICK, "smoke", [0], tmp_path / "runs", {})
    dirs = {row.label: cfg.run_dir for row, _, cfg in plan}
    assert dirs["am+aug"] == dirs["am+aug-masked"] and dirs["am+mask"] == dirs["am+mask-gt"]
    assert dirs["am+aug"] != dirs["am+mask"]
    assert Path(dirs["am+mask-gt"]).name.startswith(f"{PICK}-am_mask-s0-")
    # The trainer's own (unmasked) evaluation of am+aug must not stand in for its masked row.
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    steps = TrainConfig.preset("smoke").steps
    for _, _, cfg in plan[:1]:
        trainer(cfg)
        records = [EpisodeRecord(i, i, True, 5) for i in range(4)]
        EvalResult(PICK, "am+aug", [VariantResult("id", records)], seed=0, step=steps).save_json(
            Path(cfg.run_dir) / "eval" / "results.json"
        )
    results = run_experiment(
        "masking", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"])
    )
    calls = {
        (Path(c).name, kw.get("input_masks"), Path(kw["out"]).name) for c, kw in evaluator.calls
    }
    aug_run, mask_run = Path(dirs["am+aug"]).name, Path(dirs["am+mask"]).name
    assert calls == {
        (aug_run, "tracked", "masks-tracked"),
        (mask_run, None, "eval"),  # the run's own masks: auto
        (mask_run, "gt", "masks-gt"),
        (mask_run, "tracked", "tracker-flow_rigid"),  # the same masks, another tracker
    }
    # Tracked rows without a tracker of their own track with the training tracker ("train"),
    # as their committed records did, not with the runs' default test-time tracker.
    tracker = {Path(kw["out"]).name: kw.get("input_tracker") for _, kw in evaluator.calls}
    assert tracker == {"masks-tracked": "train", "eval": "train", "masks-gt": None,
                       "tracker-flow_rigid": "flow:rigid"}  # fmt: skip
    assert set(results) == {"am+aug", "am+aug-masked", "am+mask", "am+mask-gt", "am+mask-rigid"}
    assert results["am+aug"][0].variant("id").successes == 4  # the trainer's own, reused
    assert len(trainer.configs) == 2  # one run per training, not per row


def test_dev_trials_are_another_seed_with_records_and_reports_of_their_own(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    argv = ["regions", "--task", PICK, "--preset", "smoke", "--rows", "am", "--trials", "dev"]
    argv += ["--runs-dir", str(tmp_path / "runs"), "--variants", "id"]
    import os

    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        from unittest import mock

        with mock.patch("mmil.experiments.runner.evaluate", evaluator):
            assert main(argv, train_fn=trainer) == 0
        assert (tmp_path / "results" / "dev" / f"regions_{PICK}.json").is_file()
        assert not (tmp_path / "results" / f"regions_{PICK}.json").exists()
        ((_, kwargs),) = evaluator.calls
        assert kwargs["seed"] == 1000 and Path(kwargs["out"]).name == "trials-1000"
        assert main([*argv, "--eval-seed", "7"], train_fn=trainer) == 2  # two trial sets named
    finally:
        os.chdir(cwd)


def test_a_run_measured_by_another_experiment_is_not_evaluated_again(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"]))
    evaluator.calls.clear()
    results = run_experiment(
        "masking", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"])
    )
    scored = {(Path(c).name.split("-s0-")[0], kw.get("input_masks")) for c, kw in evaluator.calls}
    # regions' am+aug stands in for masking's am+aug; its masked rollouts are new, and so is
    # the am+mask run with both of its masks.
    assert scored == {
        (f"{PICK}-am_aug", "tracked"),
        (f"{PICK}-am_mask", None),
        (f"{PICK}-am_mask", "gt"),
        (f"{PICK}-am_mask", "tracked"),  # with the rigid-part tracker
    }
    twin = results["am+aug"][0]
    assert twin.method == "am+aug" and twin.variant("id").episodes == 4
    saved = ExperimentRecords.load(tmp_path / "results" / f"masking_{PICK}.json")
    assert {r.row for r in saved.runs} == {
        "am+aug", "am+aug-masked", "am+mask", "am+mask-gt", "am+mask-rigid",
    }  # fmt: skip


def test_running_another_seed_keeps_the_seeds_already_planned(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator, seeds=[0, 1]))
    results = run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator, seeds=[2]))
    assert all(sorted(by_seed) == [0, 1, 2] for by_seed in results.values())
    saved = ExperimentRecords.load(tmp_path / "results" / f"regions_{PICK}.json")
    assert [(row, seed) for row, seed, _ in saved.plan] == [
        (row, seed) for row in ("am", "aug", "am+aug") for seed in (0, 1, 2)
    ]
    # A changed config names another run for the same row and seed: it replaces that entry.
    run_experiment(
        "regions", PICK, **_kwargs(tmp_path, trainer, evaluator, seeds=[2], overrides={"lr": 1e-3})
    )
    saved = ExperimentRecords.load(tmp_path / "results" / f"regions_{PICK}.json")
    assert len(saved.plan) == 9 and len({i for _, _, i in saved.plan}) == 9


def test_recipes_on_another_env_train_its_task_there_and_score_its_variants(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    env = "_external_envs:make_reach_for_task"
    results = run_experiment(
        "recipes", "reach",
        **_kwargs(tmp_path, trainer, evaluator, overrides={"env": env}, variants=["easy"]),
    )  # fmt: skip
    assert [c.env for c in trainer.configs] == [env] * 5
    assert {c.task for c in trainer.configs} == {"reach"}
    assert all(c.views == () for c in trainer.configs)  # the dataset's cameras, whatever they are
    assert [kw["variants"] for _, kw in evaluator.calls] == [["easy"]] * 5
    assert set(results) == {"original", "aug", "am+aug", "am+mask", "am+mask+objmix"}
    assert (tmp_path / "results" / "recipes_reach.md").is_file()
    # The env names the runs: the built-in task's runs of the same rows are other runs.
    builtin = plan_runs("recipes", PICK, "smoke", [0], tmp_path / "runs", {})
    theirs = plan_runs("recipes", PICK, "smoke", [0], tmp_path / "runs", {"env": env})
    assert {run_identity(c) for *_, c in builtin}.isdisjoint(run_identity(c) for *_, c in theirs)
    with pytest.raises(ConfigError, match="'variant' keyword"):
        run_experiment(
            "recipes", "reach", **_kwargs(
                tmp_path, trainer, evaluator, variants=["easy"],
                overrides={"env": "_external_envs:make_reach_without_variants"},
            ),
        )  # fmt: skip


def test_recipes_on_a_builtin_task_reuse_the_runs_the_paper_experiments_measured(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    run_experiment("regions", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"]))
    trained = len(trainer.configs)
    run_experiment("recipes", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"]))
    # aug and am+aug are regions' runs: only original and the two masking recipes are new.
    assert [f"{c.method}/{c.aug}/{c.aug_object_p}" for c in trainer.configs[trained:]] == [
        "original/none/0.0", "am/mask/0.0", "am/mask/0.5",
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("method=original", r"method cannot be overridden in an experiment: method is each row's"),
        ('policy.views=["head"]', r"views cannot be overridden .* are each row's"),
        ("run_dir=/tmp/x", r"run_dir cannot be overridden .* under --runs-dir"),
        ("seed=3", r"seed is each run's training seed \(--seeds\)"),
    ],
)
def test_set_refuses_what_the_experiment_sets_itself(tmp_path, capsys, item, match):
    code = main(["regions", "--task", PICK, "--set", item, "--runs-dir", str(tmp_path / "r"),
                 "--out", str(tmp_path / "o"), "--dry-run"])  # fmt: skip
    assert code == 2 and re.search(match, capsys.readouterr().err)


def test_an_evaluation_left_in_its_folder_is_reused_when_its_masks_and_tracker_match(tmp_path):
    trainer, evaluator = FakeTrainer(), FakeEvaluator()
    plan = plan_runs("masking", PICK, "smoke", [0], tmp_path / "runs", {})
    cfg = next(cfg for row, _, cfg in plan if row.label == "am+mask")
    trainer(cfg)
    steps = cfg.steps
    records = [EpisodeRecord(i, i, True, 5) for i in range(4)]
    folder = Path(cfg.run_dir) / "eval" / "masks-tracked" / "tracker-flow_rigid"
    # A crash between the evaluation and its record: the report is there, the record is not.
    EvalResult(PICK, "am+mask", [VariantResult("id", records)], seed=0, step=steps,
               input_masks="tracked", input_tracker="flow:rigid").save_json(folder / "results.json")  # fmt: skip
    run_experiment("masking", PICK, **_kwargs(tmp_path, trainer, evaluator, variants=["id"],
                                              rows=["am+mask-rigid", "am+mask-gt"]))  # fmt: skip
    assert [kw.get("input_masks") for _, kw in evaluator.calls] == ["gt"]  # rigid: reused
    saved = ExperimentRecords.load(tmp_path / "results" / f"masking_{PICK}.json")
    rigid = next(r for r in saved.runs if r.row == "am+mask-rigid")
    assert rigid.result.variant("id").successes == 4


class LoggingTrainer(FakeTrainer):
    """A fake trainer that also leaves a KL log behind, as the real one does."""

    def __call__(self, config):
        run = super().__call__(config)
        scalars = run / "logs" / "scalars"
        scalars.mkdir(parents=True, exist_ok=True)
        rows = "".join(f"{s},{1.0 / s}\n" for s in range(1, 101))
        (scalars / "loss_kl.csv").write_text(rows)
        return run


def test_a_record_keeps_its_runs_training_curves(tmp_path):
    run_experiment(
        "regions", PICK, preset="smoke", seeds=[0], episodes=4, runs_dir=tmp_path,
        out=tmp_path / "o", train_fn=LoggingTrainer(), eval_fn=FakeEvaluator(), rows=["am"],
    )  # fmt: skip
    records = ExperimentRecords.load(tmp_path / "o" / f"regions_{PICK}.json")
    curve = records.runs[0].training["loss_kl"]
    assert len(curve) <= 40 and curve[0] == [1, 1.0] and curve[-1] == [100, 0.01]


def test_the_object_surface_applies_to_the_masking_row_only(tmp_path):
    plain = {r.label: c for r, _, c in plan_runs("recipes", PICK, "smoke", [0], tmp_path, {})}
    surface = plan_runs("recipes", PICK, "smoke", [0], tmp_path, {"aug_object_p": 0.3})
    by_label = {r.label: c for r, _, c in surface}
    assert by_label["am+mask"].aug_object_p == 0.3
    assert by_label["am+mask"].run_dir != plain["am+mask"].run_dir
    for label in ("original", "aug", "am+aug"):  # they never read it: the same runs
        assert by_label[label].aug_object_p == 0.0
        assert by_label[label].run_dir == plain[label].run_dir
    # The objmix row's own p wins over --set: its run is the same either way.
    assert by_label["am+mask+objmix"].aug_object_p == 0.5
    assert by_label["am+mask+objmix"].run_dir == plain["am+mask+objmix"].run_dir


def test_a_row_with_its_own_fields_shares_the_run_of_the_same_config_under_another_row(tmp_path):
    trainer = FakeTrainer()
    planned = plan_runs("recipes", PICK, "smoke", [0], tmp_path, {"aug_object_p": 0.5})
    via_set = next(cfg for row, _, cfg in planned if row.label == "am+mask")
    trainer(via_set)  # trained as plain AM + Mask with --set aug_object_p=0.5
    row = {r.label: c for r, _, c in plan_runs("recipes", PICK, "smoke", [0], tmp_path, {})}
    objmix = row["am+mask+objmix"]
    assert run_identity(objmix) == run_identity(via_set)
    assert objmix.run_dir == via_set.run_dir  # found as the twin: not trained again
    assert Path(row["am+mask"].run_dir).name.split("-")[-1] != run_identity(objmix)
