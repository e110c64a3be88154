"""The Trainer on synthetic windows: exact resume, NaN stop, EMA, logs and the loss plot."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from mmil import keys
from mmil.config.migrate import flat_layout
from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.errors import ConfigError, TrainingError
from mmil.policies import DiffusionPolicy, Normalizer
from mmil.trainers import training_state as ckpt
from mmil.trainers.logs import LossPlotHook, make_logger
from mmil.trainers.sampler import EpisodeWindowSampler, WindowStorage
from mmil.trainers.trainer import Trainer

P = 5
HW = (24, 32)  # the smoke policy's input size: no crop needed


def _steps(episodes: int = 3, length: int = 12) -> TensorDict:
    n = episodes * length
    gen = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            keys.EPISODE: torch.arange(episodes).repeat_interleave(length),
            keys.STEP: torch.arange(length).repeat(episodes),
            keys.PROPRIO: torch.randn(n, P, generator=gen),
            keys.ACTION: torch.randn(n, 7, generator=gen),
        },
        [n],
    )
    for cam in keys.CAMERAS:
        td[keys.rgb_key(cam)] = torch.randint(0, 256, (n, 3, *HW), dtype=torch.uint8, generator=gen)
    return td


def _trainer(run_dir, steps=4, hooks=(), **overrides) -> Trainer:
    torch.manual_seed(0)
    cfg = TrainConfig.preset(
        "smoke", image_size=HW, crop_size=HW, steps=steps, run_dir=str(run_dir),
        progress=False, **overrides,
    )  # fmt: skip
    run = RunConfig.resolve(cfg, P)
    td = _steps()
    base = LazyTensorStorage(len(td))
    base.set(torch.arange(len(td)), td)
    obs = [*(keys.rgb_key(c) for c in keys.CAMERAS), keys.PROPRIO]
    p = run.policy
    buffer = TensorDictReplayBuffer(
        storage=WindowStorage(base, obs, [keys.ACTION], p.n_obs_steps),
        sampler=EpisodeWindowSampler(p.n_obs_steps, p.n_action_steps, p.horizon, seed=cfg.seed),
        batch_size=cfg.batch_size,
        collate_fn=lambda x: x,
    )
    policy = DiffusionPolicy(run.policy, Normalizer.fit(td[keys.ACTION], td[keys.PROPRIO]))
    return Trainer(run, policy, buffer, run_dir, torch.device("cpu"), hooks=hooks)


def test_resumed_run_matches_an_uninterrupted_one_exactly(tmp_path):
    straight = _trainer(tmp_path / "a", steps=4)
    straight.train()
    first = _trainer(tmp_path / "b", steps=4, checkpoint_every=2)
    first.cfg.steps = 2  # stop half way, as a kill after the step-2 checkpoint would
    first.train()
    resumed = _trainer(tmp_path / "b", steps=4, checkpoint_every=2)
    resumed.load_state_dict(ckpt.load_latest_checkpoint(tmp_path / "b", resumed.run.to_dict()))
    assert resumed.step == 2
    resumed.train()
    for (name, a), b in zip(
        straight.policy.state_dict().items(), resumed.policy.state_dict().values()
    ):
        assert torch.equal(a, b), name
    assert torch.equal(
        straight.optimizer.state_dict()["state"][0]["exp_avg"],
        resumed.optimizer.state_dict()["state"][0]["exp_avg"],
    )


def test_nan_loss_raises_training_error_and_keeps_the_last_checkpoint(tmp_path):
    trainer = _trainer(tmp_path, steps=6, checkpoint_every=2)
    original = trainer.policy.compute_loss

    def poisoned(batch, generator=None, kl_weight=1.0):
        out = original(batch, generator, kl_weight)
        if trainer.step >= 3:
            out["loss"] = out["loss"] * float("nan")
        return out

    trainer.policy.compute_loss = poisoned
    with pytest.raises(TrainingError, match="nan at step 4.*step_000002.pt"):
        trainer.train()
    assert ckpt.load_latest_checkpoint(tmp_path, trainer.run.to_dict())["step"] == 2


def test_ema_starts_as_a_copy_and_then_lags_the_weights(tmp_path):
    trainer = _trainer(tmp_path, steps=3)
    trainer.train()
    weights = dict(trainer.policy.named_parameters())
    ema = dict(trainer.ema.module.named_parameters())
    name = next(n for n in weights if "unet" in n)
    assert not torch.equal(weights[name], ema[name])
    assert int(trainer.ema.n_averaged) == 3


def test_logs_csv_scalars_and_writes_the_loss_plot(tmp_path):
    trainer = _trainer(tmp_path, steps=4, hooks=[LossPlotHook()])
    history = trainer.train()
    assert [h["step"] for h in history] == [1, 2, 3, 4]
    assert {"loss", "lr", "grad_norm", "data_share", "steps_per_s"} <= set(history[-1])
    rows = (tmp_path / "logs" / "scalars" / "loss.csv").read_text().splitlines()
    assert len(rows) == 4
    assert (tmp_path / "loss.png").read_bytes()[:4] == b"\x89PNG"


def test_learning_rate_warms_up_then_decays_to_zero(tmp_path):
    trainer = _trainer(tmp_path, steps=4, warmup_steps=2)
    lrs = [h["lr"] for h in trainer.train()]
    assert lrs[1] == pytest.approx(trainer.cfg.lr)
    assert lrs[-1] == pytest.approx(0.0)


def test_tensorboard_logger_without_the_package_is_a_clear_error(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "tensorboard" else real(name, *a),
    )
    with pytest.raises(ConfigError, match="tensorboard package.*--logger csv"):
        make_logger("tensorboard", tmp_path)


def test_periodic_evaluation_scores_the_in_memory_ema_policy_of_the_step(tmp_path, monkeypatch):
    from mmil.evaluation.results import EpisodeRecord, EvalResult, VariantResult
    from mmil.trainers import evaluation

    calls = []

    def fake_evaluate(loaded, **kwargs):
        calls.append((loaded.step, kwargs["variants"]))
        records = [EpisodeRecord(0, 0, True, 1), EpisodeRecord(1, 1, False, 1)]
        return EvalResult(loaded.task, loaded.method, variants=[VariantResult("id", records)])

    monkeypatch.setattr(evaluation, "evaluate", fake_evaluate)
    trainer = _trainer(
        tmp_path, steps=4, checkpoint_every=3, hooks=[evaluation.PeriodicEvaluation(2)]
    )
    trainer.train()
    # Step 4 is the last step: the final evaluation is the run's business, not the hook's.
    assert calls == [(2, ["id"])]
    assert (tmp_path / "logs" / "scalars" / "success" / "id.csv").read_text() == "2,0.5\n"


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_weights_optimizer_state_and_checkpoint_stay_float32_under_either_precision(
    tmp_path, precision
):
    trainer = _trainer(tmp_path, steps=2, precision=precision)
    trainer.train()
    assert trainer.precision == precision
    assert all(p.dtype == torch.float32 for p in trainer.policy.parameters())
    assert all(p.dtype == torch.float32 for p in trainer.ema.module.parameters())
    moments = [s["exp_avg"] for s in trainer.optimizer.state.values()]
    assert moments and all(m.dtype == torch.float32 for m in moments)
    saved = torch.load(trainer.last_checkpoint, weights_only=False)
    assert {t.dtype for t in saved["policy"].values() if t.is_floating_point()} == {torch.float32}


def test_bf16_training_follows_the_fp32_loss_closely(tmp_path):
    losses = {}
    for precision in ("fp32", "bf16"):
        trainer = _trainer(tmp_path / precision, steps=3, log_every=1, precision=precision)
        losses[precision] = [h["loss"] for h in trainer.train()]
    assert losses["fp32"] != losses["bf16"]  # bf16 really ran
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.1)


def test_a_config_written_with_amp_loads_with_the_matching_precision():
    old = flat_layout(TrainConfig.preset("smoke").to_dict())
    del old["precision"]
    assert TrainConfig.from_dict({**old, "amp": False}).precision == "fp32"
    assert TrainConfig.from_dict({**old, "amp": True}).precision == "bf16"
    del old["aug_same_window"]
    assert TrainConfig.from_dict(old).aug_same_window is False  # trained with a plan per frame
    assert TrainConfig.preset("cpu").aug_same_window is True
