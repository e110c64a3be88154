"""End-to-end evaluation: real envs, smoke policies, run directories, the CLI, errors."""

from __future__ import annotations

# isort: off
import mmil  # noqa: F401  (selects MUJOCO_GL=egl before torchrl imports mujoco)

# isort: on

import json

import numpy as np
import pytest
import torch
from torchrl.envs import Transform

from mmil.config import layout
from mmil.errors import CheckpointError, UnknownVariantError
from mmil.eval import main
from mmil.evaluation import evaluate, resolve_variants
from mmil.evaluation.loading import load_for_evaluation, method_label
from mmil.keys import EPISODE_SEED
from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy

PLACE = "place_banana_on_plate"
PICK = "pick_bottle_from_shelf"
IMAGE_SIZE = (28, 36)
# Untrained policies rarely end an episode early: bound the episodes to keep the tests fast.
SHORT = {"max_steps": 8}


def _policy_file(path, seed: int, method: str = "am", task: str = PLACE):
    torch.manual_seed(seed)
    extra = {"task": task, "image_size": list(IMAGE_SIZE), "aug": "fractal"}
    cfg = PolicyConfig.preset("smoke", method=method, proprio_dim=9, extra=extra)
    return save_policy(path, DiffusionPolicy(cfg))


def _run_dir(tmp_path, seed: int = 0):
    """A run directory in the trainer's layout with EMA weights that differ from the raw ones."""
    from mmil.trainers import training_state as ckpt
    from mmil.trainers.optim import make_ema

    torch.manual_seed(seed)
    cfg = PolicyConfig.preset("smoke", method="original", proprio_dim=9)
    policy = DiffusionPolicy(cfg)
    ema = make_ema(policy, 0.75, 0.999)
    with torch.no_grad():
        for p in ema.module.parameters():
            p.add_(1.0)
    from mmil.config.train_config import TrainConfig

    train = TrainConfig.preset("smoke", task=PICK, method="original", aug="none").flat_dict()
    assert tuple(train["image_size"]) == IMAGE_SIZE
    run = tmp_path / "run"
    payload = {
        "config": {"train": train, "policy": cfg.to_dict()},
        "policy": policy.state_dict(),
        "ema": ema.state_dict(),
        "optimizer": {},
        "scheduler": {},
        "normalizer": policy.normalizer.state_dict(),
        "rng": {},
    }
    layout.write_config(run, payload["config"])
    ckpt.save_checkpoint(run, 5, payload)
    return run, ema


def test_smoke_eval_of_two_variants_through_the_collector(tmp_path):
    ckpt = _policy_file(tmp_path / "policy.pt", seed=0)
    result = evaluate(
        ckpt, ["id", "ood_floor"], episodes=2, videos=1, out=tmp_path / "eval", progress=False
    )
    assert [v.name for v in result.variants] == ["id", "ood_floor"]
    assert result.method == "am+aug"
    data = json.loads((tmp_path / "eval" / "results.json").read_text())
    for rec in data["variants"]:
        assert rec["episodes"] == 2 and len(rec["records"]) == 2
        assert 0 <= rec["interval"][0] <= rec["interval"][1] <= 1
        for ep in rec["records"]:
            assert ep["length"] >= 1 and ep["initial_distance"] is not None
            assert ep["success"] or ep["reason"] in ("diverged", "timeout", "terminated", "ik")
    assert "By initial robot-plate distance" in (tmp_path / "eval" / "results.md").read_text()
    assert len(list((tmp_path / "eval" / "videos").glob("*.mp4"))) == 2


def test_trial_i_starts_from_the_same_state_for_two_checkpoints(tmp_path):
    a = evaluate(
        _policy_file(tmp_path / "a.pt", 0), ["id"], episodes=3, out=tmp_path / "a", progress=False
    )
    b = evaluate(
        _policy_file(tmp_path / "b.pt", 1), ["id"], episodes=3, out=tmp_path / "b", progress=False
    )
    ra, rb = a.variant("id").records, b.variant("id").records
    assert [(r.trial, r.seed, r.initial_distance) for r in ra] == [
        (r.trial, r.seed, r.initial_distance) for r in rb
    ]
    assert len({r.initial_distance for r in ra}) == 3  # and the trials differ from each other


class _NanAfterFirstStep(Transform):
    """Puts NaN into qpos (through the env's privileged sim handle) after the first step."""

    def _reset(self, tensordict, tensordict_reset):
        self.steps = 0
        return tensordict_reset

    def _step(self, tensordict, next_tensordict):
        self.steps += 1
        if self.steps == 1:
            self.parent.base_env.sim.data.qpos[:] = np.nan
        return next_tensordict


def diverging_env(**kwargs):
    from mmil.envs import make_env

    env = make_env(**kwargs)
    env.append_transform(_NanAfterFirstStep())
    return env


def test_diverging_episode_is_recorded_as_failure_and_evaluation_goes_on(tmp_path):
    ckpt = _policy_file(tmp_path / "policy.pt", seed=0)
    result = evaluate(
        ckpt, ["id"], episodes=2, env_fn=diverging_env, out=tmp_path / "eval", progress=False
    )
    records = result.variant("id").records
    assert len(records) == 2
    assert all(not r.success and r.reason == "diverged" and r.length == 2 for r in records)


_ACTIONS: dict[int, list[torch.Tensor]] = {}


class _RecordActions(Transform):
    """Keeps every action the env receives, by episode seed, in ``_ACTIONS``."""

    def _reset(self, tensordict, tensordict_reset):
        self.seed = int(tensordict_reset.get(EPISODE_SEED))
        _ACTIONS[self.seed] = []
        return tensordict_reset

    def _step(self, tensordict, next_tensordict):
        _ACTIONS[self.seed].append(tensordict.get("action").clone())
        return next_tensordict


def recording_env(**kwargs):
    from mmil.envs import make_env

    env = make_env(**kwargs)
    env.append_transform(_RecordActions())
    return env


def _actions_of(ckpt, tmp_path, num_envs, noise):
    _ACTIONS.clear()
    result = evaluate(
        ckpt,
        ["id"],
        episodes=3,
        num_envs=num_envs,
        backend="serial",
        env_fn=recording_env,
        env_kwargs=SHORT,
        out=tmp_path / f"{num_envs}-{noise}",
        progress=False,
        noise=noise,
    )
    seeds = [r.seed for r in result.variant("id").records]
    return result, {s: torch.stack(_ACTIONS[s]) for s in seeds}


def test_episode_noise_makes_each_trial_independent_of_num_envs(tmp_path):
    ckpt = _policy_file(tmp_path / "policy.pt", seed=0, method="original")
    one, alone = _actions_of(ckpt, tmp_path, 1, "episode")
    assert one.noise == "episode"
    assert json.loads((tmp_path / "1-episode" / "results.json").read_text())["noise"] == "episode"
    _, beside = _actions_of(ckpt, tmp_path, 2, "episode")
    for seed, actions in alone.items():
        torch.testing.assert_close(beside[seed], actions, atol=1e-5, rtol=1e-5)
    # A shared generator hands a trial other noise when it runs beside another.
    _, shared_one = _actions_of(ckpt, tmp_path, 1, "shared")
    _, shared_two = _actions_of(ckpt, tmp_path, 2, "shared")
    assert any(not torch.allclose(shared_two[s], a, atol=1e-3) for s, a in shared_one.items())


def test_run_directory_loads_the_ema_weights(tmp_path):
    run, ema = _run_dir(tmp_path)
    loaded = load_for_evaluation(run)
    assert (loaded.task, loaded.method, loaded.step, loaded.image_size) == (
        PICK,
        "original",
        5,
        IMAGE_SIZE,
    )
    for name, p in loaded.policy.named_parameters():
        assert torch.equal(p, dict(ema.module.named_parameters())[name])
    assert not loaded.policy.training


def test_run_directory_prefers_the_exported_ema_policy(tmp_path):
    run, _ = _run_dir(tmp_path)
    torch.manual_seed(3)
    exported = DiffusionPolicy(PolicyConfig.preset("smoke", method="original", proprio_dim=9))
    save_policy(run / "policy.pt", exported)
    loaded = load_for_evaluation(run)
    assert loaded.task == PICK and loaded.method == "original"
    for name, p in loaded.policy.named_parameters():
        assert torch.equal(p, dict(exported.named_parameters())[name])


def test_run_directory_eval_writes_into_run_eval(tmp_path):
    run, _ = _run_dir(tmp_path)
    assert (
        main(["--checkpoint", str(run), "--variants", "id", "--episodes", "1", "--max-steps", "3"])
        == 0
    )
    assert json.loads((run / "eval" / "results.json").read_text())["variants"][0]["episodes"] == 1


def test_raises_if_checkpoint_does_not_exist(tmp_path):
    with pytest.raises(CheckpointError, match="Valid choices: a training run directory"):
        evaluate(tmp_path / "missing")


def test_raises_if_checkpoint_file_is_not_a_checkpoint(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_for_evaluation(junk)


def test_raises_if_variant_is_not_one_of_the_tasks(tmp_path):
    with pytest.raises(UnknownVariantError, match="Valid choices: id, ood_distractor, ood_shelf"):
        resolve_variants(PICK, ["id", "ood_floor"])
    with pytest.raises(UnknownVariantError, match="ood_floor"):
        evaluate(_policy_file(tmp_path / "p.pt", 0, task=PICK), ["ood_floor"], progress=False)


def test_cli_reports_bad_variant_with_choices(tmp_path, capsys):
    ckpt = _policy_file(tmp_path / "p.pt", 0)
    assert main(["--checkpoint", str(ckpt), "--variants", "ood_shelf"]) == 2
    out = capsys.readouterr()
    assert "Valid choices: id, ood_floor" in out.err and not out.out


def test_cli_reports_bad_inference_steps_with_the_valid_range(tmp_path, capsys):
    ckpt = _policy_file(tmp_path / "p.pt", 0)
    assert main(["--checkpoint", str(ckpt), "--inference-steps", "0"]) == 2
    out = capsys.readouterr()
    assert "num_inference_steps must be in 1.." in out.err and not out.out


def test_default_variants_are_all_of_the_tasks():
    assert resolve_variants(PLACE, None) == ["id", "ood_floor", "ood_light", "ood_colour"]


def test_method_labels_follow_the_paper_rows():
    assert method_label("am", "fractal") == "am+aug"
    assert method_label("original", "fractal") == "aug"
    assert method_label("vib_f", "none") == "vib_f"


def test_method_labels_name_the_cameras_of_a_camera_subset():
    assert method_label("am", "fractal", ("head",)) == "am+aug [head]"
    assert method_label("original", "none", ("in_hand",)) == "original [in_hand]"
    assert method_label("am", "fractal", ("in_hand", "head")) == "am+aug"


def test_cli_help_lists_the_flags(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for flag in (
        "--checkpoint",
        "--variants",
        "--episodes",
        "--num-envs",
        "--videos",
        "--seed",
        "--out",
        "--action-steps",
        "--inference-steps",
        "--noise",
    ):
        assert flag in out


def _damage(path):
    path.write_bytes(path.read_bytes()[:100])


def test_run_directory_scores_its_policy_file_even_when_the_newest_step_is_damaged(tmp_path):
    run, _ = _run_dir(tmp_path)
    torch.manual_seed(3)
    exported = DiffusionPolicy(PolicyConfig.preset("smoke", method="original", proprio_dim=9))
    save_policy(run / "policy.pt", exported, step=5)
    _damage(layout.list_checkpoints(run)[-1])
    loaded = load_for_evaluation(run)
    assert loaded.weights == run / "policy.pt" and loaded.step == 5


def test_damaged_newest_checkpoint_is_an_error_not_an_older_step(tmp_path):
    from mmil.trainers import training_state as ckpt

    run, _ = _run_dir(tmp_path)
    payload = layout.read_training_checkpoint(layout.list_checkpoints(run)[-1])
    ckpt.save_checkpoint(run, 9, {k: v for k, v in payload.items() if k not in ("format", "step")})
    _damage(run / "checkpoints" / "step_000009.pt")
    with pytest.raises(CheckpointError, match=r"step_000009.pt is corrupt.*--step N.*: 5, 9"):
        load_for_evaluation(run)
    assert load_for_evaluation(run, step=5).step == 5


def test_step_selects_a_checkpoint_and_an_unknown_step_lists_the_valid_ones(tmp_path):
    run, _ = _run_dir(tmp_path)
    save_policy(run / "policy.pt", DiffusionPolicy(PolicyConfig.preset("smoke", proprio_dim=9)))
    loaded = load_for_evaluation(run, step=5)
    assert loaded.weights == run / "checkpoints" / "step_000005.pt" and loaded.step == 5
    with pytest.raises(CheckpointError, match="no checkpoint of step 7. Valid choices: 5"):
        load_for_evaluation(run, step=7)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("stepz", 1, "unknown TrainConfig fields \\['stepz'\\]"),
        ("steps", "ten", "steps must be an int"),
    ],
)
def test_run_config_with_unknown_or_ill_typed_fields_is_refused(tmp_path, field, value, match):
    run, _ = _run_dir(tmp_path)
    raw = json.loads((run / "config.json").read_text())
    raw["train"][field] = value
    (run / "config.json").write_text(json.dumps(raw))
    with pytest.raises(CheckpointError, match=f"config.json is not a valid run config: .*{match}"):
        load_for_evaluation(run)


def test_results_record_the_weights_file_and_step(tmp_path, capsys):
    run, _ = _run_dir(tmp_path)
    args = ["--checkpoint", str(run), "--variants", "id", "--episodes", "1", "--max-steps", "2"]
    assert main([*args, "--step", "5"]) == 0
    data = json.loads((run / "eval" / "results.json").read_text())
    assert data["weights"] == str((run / "checkpoints" / "step_000005.pt").resolve())
    assert data["step"] == 5


def test_results_record_inference_settings_given_at_evaluation_and_only_those(tmp_path, capsys):
    from mmil.evaluation.results import EvalResult

    run, _ = _run_dir(tmp_path)
    args = ["--checkpoint", str(run), "--variants", "id", "--episodes", "1", "--max-steps", "2"]
    assert main([*args, "--out", str(tmp_path / "plain")]) == 0
    assert "inference" not in json.loads((tmp_path / "plain" / "results.json").read_text())
    assert main([*args, "--inference-steps", "2", "--out", str(tmp_path / "k2")]) == 0
    data = json.loads((tmp_path / "k2" / "results.json").read_text())
    policy = load_for_evaluation(run).policy.config
    assert data["inference"] == {
        "sampler": policy.sampler,
        "num_inference_steps": 2,
        "n_action_steps": policy.n_action_steps,
    }
    assert EvalResult.from_dict(data).inference == data["inference"]
    report = (tmp_path / "k2" / "results.md").read_text()
    assert "Inference settings given at evaluation: sampler " in report
    assert "num_inference_steps 2" in report


def test_unwritable_out_fails_before_the_first_rollout(tmp_path, monkeypatch, capsys):
    import mmil.evaluation.scoring as eval_module

    def no_rollouts(*args, **kwargs):
        raise AssertionError("a rollout ran before --out was checked")

    monkeypatch.setattr(eval_module, "run_variant", no_rollouts)
    ckpt = _policy_file(tmp_path / "p.pt", 0)
    assert main(["--checkpoint", str(ckpt), "--out", "/proc/mmil-eval"]) == 2
    assert "'/proc/mmil-eval' cannot be created or written" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "match"),
    [
        (["--max-steps", "0"], "max_steps must be an integer >= 1, got 0"),
        (["--threads", "-1"], "--threads must be >= 0"),
        (["--seed", "-1"], "seed must be >= 0"),
        (["--worker-timeout", "nan"], "worker_timeout_s a finite number > 0"),
        (["--device", "tpu"], "unknown device 'tpu'. Valid choices: auto, cpu, cuda"),
    ],
)
def test_cli_refuses_out_of_range_values_on_stderr(tmp_path, capsys, flags, match):
    ckpt = _policy_file(tmp_path / "p.pt", 0)
    assert main(["--checkpoint", str(ckpt), *flags]) == 2
    out = capsys.readouterr()
    assert match in out.err and not out.out


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_device_without_a_gpu_is_a_clear_error(tmp_path, capsys):
    ckpt = _policy_file(tmp_path / "p.pt", 0)
    assert main(["--checkpoint", str(ckpt), "--device", "cuda"]) == 2
    assert "device 'cuda' requested but CUDA is not available. Valid: cpu, auto" in (
        capsys.readouterr().err
    )


def test_rollout_flags_are_the_policy_fields_with_their_docs(capsys):
    from mmil.core.flags import field_docs
    from mmil.policies import PolicyConfig

    with pytest.raises(SystemExit):
        main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    docs = field_docs(PolicyConfig)
    for flag, name in (
        ("--action-steps", "n_action_steps"),
        ("--inference-steps", "num_inference_steps"),
        ("--sampler", "sampler"),
    ):
        assert f"{flag} " in text and docs[name] in text
    with pytest.raises(SystemExit):
        main(["--checkpoint", "x", "--sampler", "ddpm"])  # not a rollout sampler
    assert "invalid choice: 'ddpm'" in capsys.readouterr().err
