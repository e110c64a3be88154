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
