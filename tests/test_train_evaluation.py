"""Tests of mmil.trainers.evaluation: what the periodic and final evaluations ask mmil.eval for."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

from mmil.trainers import evaluation
from mmil.trainers.config import TrainConfig


def test_periodic_evaluation_names_the_step_it_evaluates(tmp_path, monkeypatch):
    calls, logged = [], []

    def fake_evaluate(run_dir, **kwargs):
        calls.append((Path(run_dir), kwargs["step"], kwargs["variants"]))
        return SimpleNamespace(variants=[SimpleNamespace(name="id", rate=0.25)])

    monkeypatch.setattr(evaluation, "_evaluate_function", lambda: fake_evaluate)
    trainer = SimpleNamespace(
        step=4,
        cfg=TrainConfig.preset("smoke", steps=10, device="cpu", progress=False),
        run_dir=tmp_path,
        last_checkpoint=tmp_path / "checkpoints" / "step_000004.pt",
        logger=SimpleNamespace(log_scalar=lambda *a, **k: logged.append(a)),
        policy=SimpleNamespace(train=lambda: None),
    )
    evaluation.PeriodicEvaluation(every=2).on_step(trainer, {})
    # A policy.pt exported by an earlier finish of a resumed run must not be scored instead.
    assert calls == [(tmp_path, 4, ["id"])]
    assert logged == [("success/id", 0.25)]


def test_final_evaluation_leaves_the_choice_of_weights_to_mmil_eval(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr(
        evaluation, "_evaluate_function", lambda: lambda run_dir, **kw: seen.update(kw)
    )
    evaluation.evaluate_run(tmp_path, TrainConfig.preset("smoke", device="cpu"))
    assert "step" not in seen  # mmil.eval then scores RUN_DIR/policy.pt
