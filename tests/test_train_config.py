"""Training configuration, presets and the generated command-line flags."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mmil.config.migrate import flat_layout
from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.errors import ConfigError
from mmil.train import parse_args
from mmil.trainers.flags import field_docs
from mmil.trainers.optim import ema_decay, warmup_cosine


def test_paper_preset_matches_table_one():
    cfg = TrainConfig.preset("paper")
    run = RunConfig.resolve(cfg, proprio_dim=10)
    assert cfg.image_size == (240, 320) and cfg.crop_size == (216, 288)
    assert (cfg.lr, cfg.weight_decay, cfg.batch_size, cfg.warmup_steps) == (1e-4, 1e-6, 64, 500)
    assert cfg.betas == (0.95, 0.999) and cfg.ema_max_decay == 0.9999
    p = run.policy
    assert (p.n_obs_steps, p.n_action_steps, p.horizon) == (2, 8, 16)
    assert (p.num_train_timesteps, p.num_inference_steps, p.encoder) == (100, 8, "resnet18_gn")
    assert p.image_shape == (216, 288)


def test_no_arguments_give_the_embedded_default():
    cfg, policy_overrides, resume, _ = parse_args([])
    assert (cfg.task, cfg.method, cfg.aug, cfg.preset_name) == (
        "pick_bottle_from_shelf",
        "am",
        "mask",
        "cpu",
    )
    assert policy_overrides == {} and resume is None


def test_flags_override_preset_values():
    cfg, policy, _, _ = parse_args(
        ["--preset", "paper", "--steps", "7", "--views", "head", "--precision", "fp32", "--betas", "0.9", "0.99",
         "--policy-down-dims", "32", "64", "--policy-num-inference-steps", "4"]
    )  # fmt: skip
    assert (cfg.steps, cfg.views, cfg.precision, cfg.betas) == (7, ("head",), "fp32", (0.9, 0.99))
    assert cfg.lr == 1e-4  # untouched preset value
    assert policy == {"down_dims": (32, 64), "num_inference_steps": 4}


@pytest.mark.parametrize(
    ("flag", "value", "match"),
    [
        (
            "--method",
            "foo",
            "unknown method 'foo'. Valid choices: original, vib_h, vib_f, vib_hf, am",
        ),
        ("--preset", "laptop", "unknown preset 'laptop'. Valid choices: smoke, cpu, paper"),
        ("--views", "head,wrist", "unknown view 'wrist'. Valid choices: head, in_hand"),
        ("--aug", "mixup", "unknown aug 'mixup'. Valid choices: none, fractal"),
        ("--logger", "neptune", "unknown logger 'neptune'"),
        ("--precision", "fp16", "unknown precision 'fp16'. Valid choices: auto, fp32, bf16"),
    ],
)
def test_unknown_names_raise_config_error_listing_choices(flag, value, match):
    with pytest.raises(ConfigError, match=match):
        parse_args([flag, value])


def test_crop_larger_than_image_is_rejected():
    with pytest.raises(ConfigError, match="crop_size"):
        TrainConfig.preset("cpu", crop_size=(100, 128))


def test_unknown_field_is_rejected():
    with pytest.raises(ConfigError, match="unknown TrainConfig fields \\['stepz'\\]"):
        TrainConfig.preset("cpu", stepz=3)


def test_policy_fields_owned_by_training_cannot_be_overridden():
    with pytest.raises(ConfigError, match="crop-size"):
        RunConfig.resolve(TrainConfig.preset("smoke"), 4, {"image_shape": (8, 8)})


def test_config_round_trips_through_json_dict():
    run = RunConfig.resolve(TrainConfig.preset("smoke", views=("in_hand",)), 4)
    assert RunConfig.from_dict(run.to_dict()) == run


def test_every_field_has_help_text():
    docs = field_docs(TrainConfig)
    import dataclasses

    assert {f.name for f in dataclasses.fields(TrainConfig)} <= set(docs)


def test_warmup_cosine_schedule_and_ema_decay():
    f = warmup_cosine(10, 110)
    assert f(5) == 0.5 and f(10) == 1.0 and f(110) == 0.0
    assert ema_decay(0, 0.75, 0.999) == 0.0
    assert ema_decay(100, 0.75, 0.999) == pytest.approx(1 - 101**-0.75)
    assert ema_decay(10**9, 0.75, 0.999) == 0.999


def test_vib_on_a_camera_outside_the_views_fails_before_any_data_work():
    with pytest.raises(ConfigError, match="in_hand"):
        parse_args(["--method", "vib_h", "--views", "head"])


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"steps": "10"}, r"TrainConfig.steps must be an int, got '10' \(str\)"),
        ({"lr": float("nan")}, "TrainConfig.lr must be a finite float, got nan"),
        ({"lr": float("inf")}, "TrainConfig.lr must be a finite float, got inf"),
        ({"progress": 1}, "TrainConfig.progress must be a bool, got 1"),
        (
            {"image_size": (28, "36")},
            r"TrainConfig.image_size must be a list of 2 values \(int, int\)",
        ),
        ({"seed": -1}, "seed must be >= 0, got -1"),
        ({"betas": (0.9, 1.5)}, r"betas must lie in \[0, 1\)"),
        ({"weight_decay": -1.0}, "weight_decay must be >= 0"),
    ],
)
def test_wrong_types_and_values_are_refused_naming_the_field(overrides, match):
    with pytest.raises(ConfigError, match=match):
        TrainConfig.preset("smoke", **overrides)


def test_an_int_for_a_float_field_becomes_a_float():
    assert TrainConfig.preset("smoke", lr=1).lr == 1.0
    assert isinstance(TrainConfig.preset("smoke", lr=1).lr, float)


def test_ill_typed_run_config_is_refused_at_load_with_the_field_name():
    data = RunConfig.resolve(TrainConfig.preset("smoke"), 4).to_dict()
    data["optim"]["steps"] = "ten"
    with pytest.raises(ConfigError, match="TrainConfig.steps must be an int, got 'ten'"):
        RunConfig.from_dict(data)
    data["optim"]["steps"] = 4
    data["policy"]["horizon"] = 8.5
    with pytest.raises(ConfigError, match="PolicyConfig.horizon must be an int, got 8.5"):
        RunConfig.from_dict(data)


def test_lr_nan_flag_is_a_config_error():
    with pytest.raises(ConfigError, match="lr must be a finite float, got nan"):
        parse_args(["--preset", "smoke", "--lr", "nan"])


def test_place_runs_longer_chunks_by_default_and_a_flag_wins():
    from mmil.config.resolved import RunConfig
    from mmil.config.train_config import TrainConfig

    place = TrainConfig.preset("cpu", task="place_banana_on_plate")
    assert RunConfig.resolve(place, proprio_dim=9).policy.n_action_steps == 15
    assert RunConfig.resolve(TrainConfig.preset("cpu"), proprio_dim=9).policy.n_action_steps == 8
    chosen = RunConfig.resolve(place, proprio_dim=9, policy_overrides={"n_action_steps": 8})
    assert chosen.policy.n_action_steps == 8
    smoke = TrainConfig.preset("smoke", task="place_banana_on_plate")
    assert RunConfig.resolve(smoke, proprio_dim=9).policy.n_action_steps == 4


def _saved_run(tmp_path, cfg, **policy_overrides):
    """A run directory's config.json as python -m mmil.train writes it."""
    from mmil.config import layout

    run = RunConfig.resolve(cfg, proprio_dim=9, policy_overrides=policy_overrides)
    layout.write_config(tmp_path / "run", run.to_dict())
    return tmp_path / "run", run


def test_config_file_reproduces_the_saved_run_in_a_new_run_directory(tmp_path):
    saved = TrainConfig.preset(
        "smoke", task="place_banana_on_plate", aug="none", seed=3, run_dir=str(tmp_path / "old")
    )
    run_dir, run = _saved_run(tmp_path, saved, num_inference_steps=3)
    for path in (run_dir, run_dir / "config.json"):
        cfg, policy_overrides, resume, _ = parse_args(["--config", str(path)])
        assert resume is None and cfg.run_dir == ""  # a new run, not the saved one's folder
        again = RunConfig.resolve(cfg, proprio_dim=9, policy_overrides=policy_overrides)
        assert again.policy == run.policy
        assert again.train.flat_dict() == {**run.train.flat_dict(), "run_dir": ""}


def test_flags_beside_a_config_file_override_its_values(tmp_path):
    run_dir, run = _saved_run(tmp_path, TrainConfig.preset("smoke", seed=3))
    cfg, policy_overrides, _, _ = parse_args(
        ["--config", str(run_dir), "--seed", "4", "--policy-num-inference-steps", "2"]
    )
    resolved = RunConfig.resolve(cfg, proprio_dim=9, policy_overrides=policy_overrides)
    assert (cfg.seed, cfg.steps) == (4, run.train.steps)
    assert resolved.policy.num_inference_steps == 2


def test_config_file_of_an_older_run_loads(tmp_path):
    """Runs written before ``precision`` and ``aug_same_window`` existed store ``amp``."""
    import json

    run_dir, _ = _saved_run(tmp_path, TrainConfig.preset("smoke"))
    raw = flat_layout(json.loads((run_dir / "config.json").read_text()))
    del raw["precision"], raw["aug_same_window"]
    raw["amp"] = False
    (run_dir / "config.json").write_text(json.dumps(raw))
    cfg, _, _, _ = parse_args(["--config", str(run_dir)])
    assert (cfg.precision, cfg.aug_same_window) == ("fp32", False)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--config", "{tmp}/nowhere.json"], "config file '.*nowhere.json' does not exist"),
        (["--config", "{run}", "--preset", "cpu"], "--preset and --config both"),
        (["--config", "{run}", "--resume", "{run}"], "--config starts a new run"),
    ],
)
def test_bad_config_file_uses_are_refused(tmp_path, args, match):
    run_dir, _ = _saved_run(tmp_path, TrainConfig.preset("smoke"))
    with pytest.raises(ConfigError, match=match):
        parse_args([a.format(tmp=tmp_path, run=run_dir) for a in args])


def test_config_file_with_an_unknown_field_names_it(tmp_path):
    import json

    path = tmp_path / "config.json"
    run_dir, _ = _saved_run(tmp_path, TrainConfig.preset("smoke"))
    raw = json.loads((run_dir / "config.json").read_text())
    raw["stepz"] = 1
    path.write_text(json.dumps(raw))
    with pytest.raises(ConfigError, match=r"config.json is not a valid run config: .*stepz"):
        parse_args(["--config", str(path)])


def test_a_bad_mask_tracker_spec_is_refused_before_any_data_work(tmp_path, monkeypatch):
    import mmil.trainers.run as run_module
    from mmil.config.train_config import TrainConfig
    from mmil.errors import ConfigError
    from mmil.trainers.run import train

    # Touching the data (collecting, opening the demos) would fail the test.
    monkeypatch.setattr(run_module, "open_training_data", None)
    monkeypatch.setattr(run_module, "prepare_demos", None)
    cfg = TrainConfig.preset("smoke", tracker="kalman", run_dir=str(tmp_path / "run"))
    with pytest.raises(ConfigError, match="tracker 'kalman' is not a valid spec"):
        train(cfg)


BEFORE_NESTING = Path(__file__).parent / "data" / "config_before_nesting.json"


def test_a_config_json_written_before_the_policy_was_nested_loads(tmp_path):
    """``{"train": ..., "policy": ...}``, as runs before the nested config wrote it."""
    import shutil

    from mmil.config.identity import config_identity

    legacy = json.loads(BEFORE_NESTING.read_text())
    run = RunConfig.from_dict(legacy)
    assert (run.train.method, run.train.views, run.train.crop_size) == (
        "am",
        ("in_hand",),
        (24, 32),
    )
    assert (run.policy.num_inference_steps, run.train.seed, run.train.task) == (
        3,
        3,
        "place_banana_on_plate",
    )
    # Its checkpoints (which store the same dict) still match the run on --resume.
    assert config_identity(legacy) == config_identity(run.to_dict())
    (tmp_path / "run").mkdir()
    shutil.copy(BEFORE_NESTING, tmp_path / "run" / "config.json")
    cfg, policy_overrides, _, _ = parse_args(["--config", str(tmp_path / "run")])
    again = RunConfig.resolve(cfg, proprio_dim=9, policy_overrides=policy_overrides)
    assert again.policy == run.policy and again.train.run_dir == ""


def test_an_old_layout_whose_train_and_policy_disagree_is_refused():
    legacy = json.loads(BEFORE_NESTING.read_text())
    legacy["train"]["method"] = "original"
    with pytest.raises(ConfigError, match="train.method 'original' differs from its policy.method"):
        RunConfig.from_dict(legacy)


def test_the_policy_is_nested_and_its_fields_are_defined_once():
    import dataclasses

    from mmil.policies.config import PolicyConfig

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    assert not names & {"method", "views", "crop_size"} and "policy" in names
    cfg = TrainConfig.preset("smoke", method="original", crop_size=(20, 30), policy={"horizon": 16})
    assert cfg.policy == PolicyConfig.preset(
        "smoke", method="original", image_shape=(20, 30), horizon=16
    )
    assert (cfg.method, cfg.crop_size) == ("original", (20, 30))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.replace(views=("head",), seed=5).policy.views == ("head",)


def test_the_flat_layout_is_the_one_before_the_nesting():
    legacy = json.loads(BEFORE_NESTING.read_text())["train"]
    run = RunConfig.from_dict(json.loads(BEFORE_NESTING.read_text()))
    from mmil.config.identity import NEUTRAL_VALUES

    flat = run.train.flat_dict()
    # Fields added since load at their neutral value (how that run was trained).
    added = {k for k in flat.keys() - legacy.keys() if flat[k] == NEUTRAL_VALUES.get(k, object())}
    assert added == {"aug_colour_p", "aug_object_p", "vib_warmup", "env", "log_group",
                     "eval_tracker"}  # fmt: skip
    assert {k: v for k, v in flat.items() if k not in added} == legacy


def test_policy_flags_users_know_come_from_the_policy_fields(capsys):
    from mmil.policies.config import PolicyConfig

    with pytest.raises(SystemExit):
        parse_args(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    docs = field_docs(PolicyConfig)
    for flag, name in (("--method", "method"), ("--crop-size", "image_shape")):
        assert f"{flag} " in help_text and docs[name] in help_text
    assert "--policy-method" not in help_text and "--policy-image-shape" not in help_text


def test_one_list_of_fields_that_do_not_change_a_run_serves_resume_and_identity():
    from mmil.config import identity as experiment
    from mmil.config.identity import (
        NEUTRAL_VALUES,
        OPERATIONAL_FIELDS,
        RESUMABLE_FIELDS,
        config_identity,
        identity_fields,
    )

    assert set(OPERATIONAL_FIELDS) < set(RESUMABLE_FIELDS)
    base = TrainConfig.preset("smoke")
    # What may change on resume but changes what is learned: same checkpoint, another run.
    longer = base.replace(steps=9)
    assert identity_fields(longer.flat_dict(), resume=True) == identity_fields(
        base.flat_dict(), resume=True
    )
    assert experiment.run_identity(longer) != experiment.run_identity(base)
    # What changes neither.
    elsewhere = base.replace(device="cpu", keep_checkpoints=7, run_dir="x")
    assert experiment.run_identity(elsewhere) == experiment.run_identity(base)
    # A field at its neutral value counts as absent in both: a checkpoint written before the
    # field existed still resumes.
    run = flat_layout(RunConfig.resolve(base, 9).to_dict())
    older = {k: v for k, v in run.items() if k not in NEUTRAL_VALUES}
    assert config_identity(older) == config_identity(run)
    assert config_identity({**run, "detector": "gt"}) != config_identity(run)


def test_the_field_metadata_gives_the_lists_every_committed_run_identity_was_hashed_with():
    from mmil.config.identity import (
        NEUTRAL_VALUES,
        OPERATIONAL_FIELDS,
        POLICY_NEUTRAL_VALUES,
        RESUMABLE_FIELDS,
        RESUMABLE_LEARNING_FIELDS,
    )

    # The lists as they were written out by hand before they became field metadata: a change
    # here renames every committed run and orphans every record.
    assert set(RESUMABLE_LEARNING_FIELDS) == {"steps", "precision"}
    assert set(OPERATIONAL_FIELDS) == {
        "checkpoint_every", "keep_checkpoints", "log_every", "eval_every", "eval_episodes",
        "eval_variants", "eval_seed", "final_eval", "device", "num_threads", "num_workers",
        "run_dir", "logger", "log_group", "progress",
        "eval_tracker",  # added later; outside every identity, so it renamed nothing
    }  # fmt: skip
    assert set(RESUMABLE_FIELDS) == set(OPERATIONAL_FIELDS) | set(RESUMABLE_LEARNING_FIELDS)
    assert NEUTRAL_VALUES == {
        "detector": "color", "tracker": "flow", "aug_colour_p": 0.0, "aug_object_p": 0.0,
        "vib_warmup": 0, "env": "", "log_group": "", "eval_tracker": "train",
    }  # fmt: skip
    assert POLICY_NEUTRAL_VALUES == {"head": "diffusion"}


def test_the_presets_crop_follows_frames_of_another_size_unless_given():
    # The cpu preset crops ~90 % of its 96x128 frames; a 64x64 dataset gets ~90 % of its own
    # (the fixed 88x116 did not fit it), a 120x160 one too (88x116 kept only 53 % of it).
    assert TrainConfig.preset("cpu").crop_size == (88, 116)
    assert TrainConfig.preset("cpu", image_size=(64, 64)).crop_size == (59, 58)
    assert TrainConfig.preset("cpu", image_size=(120, 160)).crop_size == (110, 145)
    assert TrainConfig.preset("cpu", image_size=(64, 64), crop_size=(60, 60)).crop_size == (60, 60)


def test_sections_validate_themselves_and_short_names_reach_the_same_field():
    from mmil.config.sections import AugmentConfig, OptimConfig

    with pytest.raises(ConfigError, match="aug_p must lie in"):
        AugmentConfig(p=2.0)
    with pytest.raises(ConfigError, match="TrainConfig.steps must be an int"):
        OptimConfig(steps="ten")
    by_short = TrainConfig.preset("smoke", aug_p=0.5, steps=7, eval_seed=1000)
    by_section = TrainConfig.preset(
        "smoke", augment={"p": 0.5}, optim={"steps": 7}, eval={"seed": 1000}
    )
    assert by_short == by_section
    assert (by_short.augment.p, by_short.optim.steps, by_short.eval.seed) == (0.5, 7, 1000)
    assert (by_short.aug_p, by_short.steps, by_short.eval_seed) == (0.5, 7, 1000)
    by_short.steps = 9  # a short name writes its section's field
    assert by_short.optim.steps == 9
    with pytest.raises(ConfigError, match=r"unknown OptimConfig fields \['stepz'\]"):
        TrainConfig.preset("smoke", optim={"stepz": 1})


def test_dotted_and_short_flags_set_the_same_field(capsys):
    dotted, *_ = parse_args(["--preset", "smoke", "--augment.p", "0.5", "--optim.steps", "7"])
    short, *_ = parse_args(["--preset", "smoke", "--aug-p", "0.5", "--steps", "7"])
    assert dotted == short and dotted.augment.p == 0.5 and dotted.optim.steps == 7
    with pytest.raises(SystemExit):
        parse_args(["--help"])
    text = capsys.readouterr().out
    assert "--augment.p" in text and "--aug-p" in text and "TrainConfig.optim" in text


def test_a_config_written_before_the_test_time_tracker_keeps_its_training_tracker():
    from mmil.config.identity import config_identity

    cfg = TrainConfig.preset("smoke", aug="mask")
    assert cfg.eval.tracker == "auto"  # new runs: flow:rigid at test (mmil.evaluation.input_masks)
    nested = cfg.to_dict()
    assert nested["format"] == 4 and nested["eval"]["tracker"] == "auto"
    old = {
        **nested,
        "format": 3,
        "eval": {k: v for k, v in nested["eval"].items() if k != "tracker"},
    }
    assert TrainConfig.from_dict(old).eval.tracker == "train"  # as those runs were evaluated
    flat = {k: v for k, v in flat_layout(nested).items() if k != "eval_tracker"}
    assert TrainConfig.from_dict({**flat, "format": 2}).eval.tracker == "train"
    # Given, it is kept; and it names no run (an operational field).
    assert TrainConfig.from_dict({**old, "eval": {"tracker": "flow"}}).eval.tracker == "flow"
    assert config_identity(TrainConfig.from_dict(old).to_dict()) == config_identity(nested)


def test_every_config_layout_migrates_to_the_same_config():
    from mmil.config.migrate import CONFIG_FORMAT, migrate

    cfg = TrainConfig.preset("smoke", seed=3, aug_p=0.5, steps=7)
    nested = cfg.to_dict()
    assert nested["format"] == CONFIG_FORMAT and nested["optim"]["steps"] == 7
    flat = flat_layout(nested)  # format 2: the flat fields beside the policy
    assert "optim" not in flat and flat["aug_p"] == 0.5
    train = {k: v for k, v in flat.items() if k != "policy"}
    aliases = {"method": cfg.method, "views": list(cfg.views), "crop_size": list(cfg.crop_size)}
    oldest = {"train": {**train, **aliases}, "policy": flat["policy"]}  # format 1
    for layout in (nested, flat, oldest):
        assert TrainConfig.from_dict(layout) == cfg
    # A hand-written file may name a field by its short name beside the sections.
    hand = {k: v for k, v in nested.items()}
    hand["optim"] = {k: v for k, v in nested["optim"].items() if k != "steps"}
    assert TrainConfig.from_dict({**hand, "steps": 7}) == cfg
    with pytest.raises(ConfigError, match="gives steps twice"):
        TrainConfig.from_dict({**nested, "steps": 8})
    with pytest.raises(ConfigError, match="unknown config format 9"):
        migrate({**nested, "format": 9})


def test_an_old_layout_without_aug_loads_as_the_fractal_run_it_was():
    """Formats 1 and 2 were written while fractal PixMix was the default; a hand-written current
    file without ``aug`` takes today's default (mask)."""
    nested = TrainConfig.preset("smoke").to_dict()
    flat = flat_layout(nested)
    del flat["aug"]
    assert TrainConfig.from_dict(flat).aug == "fractal"
    del nested["augment"]["kind"]
    assert TrainConfig.from_dict(nested).aug == "mask"
