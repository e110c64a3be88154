"""``mmil.collect --env FACTORY``: collecting from an environment other than the built-in one."""

from __future__ import annotations

import pytest

from mmil.collect import main
from mmil.data.collection import collect
from mmil.errors import ConfigError


def test_an_env_without_a_scripted_expert_is_refused_naming_what_it_lacks(tmp_path):
    with pytest.raises(ConfigError, match="without scripted_expert, max_steps, control_hz"):
        collect("reach", "id", episodes=1, out=tmp_path / "d", image_size=(28, 36),
                env="_external_envs:make_fake_task_env")  # fmt: skip
    assert not (tmp_path / "d" / "meta.json").exists()


def test_a_factory_that_does_not_import_is_a_user_error(tmp_path, capsys):
    code = main(["--env", "no_such_module:make_env", "--task", "x", "--episodes", "1",
                 "--out", str(tmp_path / "d"), "--no-progress"])  # fmt: skip
    assert code == 2
    assert "no_such_module" in capsys.readouterr().err


@pytest.mark.slow
def test_train_with_an_env_collects_its_demos_and_evaluates_the_policy_in_it(tmp_path, monkeypatch):
    import json

    from mmil import train
    from mmil.data import load_demos

    monkeypatch.chdir(tmp_path)  # the default dataset folder data/<task>-id-HxW is relative
    env = "_external_envs:make_sim_with_expert"
    assert train.main([
        "--preset", "smoke", "--env", env, "--task", "pick_bottle_from_shelf",
        "--run-dir", "run", "--eval-variants", "id,ood_light", "--eval-episodes", "1",
        "--no-progress",
    ]) == 0  # fmt: skip
    demos = load_demos(tmp_path / "data" / "pick_bottle_from_shelf-id-28x36")
    assert demos.meta.extra["env"] == env and demos.meta.num_episodes == 2
    results = json.loads((tmp_path / "run" / "eval" / "results.json").read_text())
    assert [v["name"] for v in results["variants"]] == ["id", "ood_light"]
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["data"]["env"] == env and config["policy"]["extra"]["env"] == env
