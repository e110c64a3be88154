"""The whole path on a Meta-World task: expert demos -> smoke training -> evaluation in the env.

Slow (about a minute on the 2-core CI machine); skipped without the metaworld extra.
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("metaworld", reason="needs the metaworld extra: pip install -e '.[metaworld]'")

from mmil import collect, eval, train  # noqa: E402
from mmil.data import load_demos  # noqa: E402


@pytest.mark.slow
def test_collect_train_and_evaluate_pick_place(tmp_path):
    data, run, out = tmp_path / "data", tmp_path / "run", tmp_path / "eval"
    assert collect.main([
        "--env", "mmil.envs.metaworld:make_env", "--task", "pick-place-v3", "--episodes", "2",
        "--image-size", "24", "32", "--out", str(data), "--no-progress",
    ]) == 0  # fmt: skip
    demos = load_demos(data)
    assert demos.meta.task == "pick-place-v3" and demos.meta.num_episodes == 2
    assert all(r.success for r in demos.meta.episodes)
    assert demos.meta.extra["env"] == "mmil.envs.metaworld:make_env"
    assert demos.cameras == ("gripper", "scene")
    assert train.main([
        "--preset", "smoke", "--data", str(data), "--run-dir", str(run), "--detector", "gt",
    ]) == 0  # fmt: skip
    assert (run / "policy.pt").is_file()
    assert eval.main([
        "--checkpoint", str(run), "--env", "mmil.envs.metaworld:pick_place",
        "--variants", "id,distractors_1", "--episodes", "1", "--max-steps", "3",
        "--out", str(out),
    ]) == 0  # fmt: skip
    results = json.loads((out / "results.json").read_text())
    assert "distractors_1" in json.dumps(results)


@pytest.mark.slow
def test_a_run_trained_with_the_env_collects_there_and_evaluates_there(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the default dataset folder data/<task>-id-HxW is relative
    assert train.main([
        "--preset", "smoke", "--env", "mmil.envs.metaworld:make_env", "--task", "pick-place-v3",
        "--detector", "gt", "--aug", "mask", "--run-dir", "run", "--eval-variants", "id",
        "--eval-episodes", "1", "--no-progress",
    ]) == 0  # fmt: skip
    assert load_demos(tmp_path / "data" / "pick-place-v3-id-28x36").meta.num_episodes == 2
    final = json.loads((tmp_path / "run" / "eval" / "results.json").read_text())
    assert final["task"] == "pick-place-v3" and final["input_masks"] == "tracked"
    assert final["input_tracker"] == "flow:rigid"  # the run's default test-time tracker
    # No --env: the run's own env, on its own task, with its test-time masks.
    assert eval.main([
        "--checkpoint", "run", "--variants", "light_2", "--episodes", "1", "--max-steps", "3",
        "--out", "again",
    ]) == 0  # fmt: skip
    again = json.loads((tmp_path / "again" / "results.json").read_text())
    assert [v["name"] for v in again["variants"]] == ["light_2"]
    assert again["input_tracker"] == "flow:rigid"
