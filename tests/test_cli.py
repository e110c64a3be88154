"""The ``mmil`` console command dispatches to the ``python -m mmil.X`` commands."""

import subprocess
import sys

import pytest

from mmil import cli


def test_every_subcommand_names_a_module_with_a_main():
    import importlib

    for name, (module, _) in cli.COMMANDS.items():
        assert callable(importlib.import_module(module).main), name


def test_a_subcommand_runs_the_module_with_the_rest_of_the_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["train", "--help"])
    assert exc.value.code == 0
    assert "--preset" in capsys.readouterr().out


def test_an_unknown_command_names_the_valid_choices(capsys):
    assert cli.main(["trian"]) == 2
    err = capsys.readouterr().err
    assert "unknown command 'trian'. Valid choices: collect, train, eval" in err


def test_no_command_prints_the_usage_and_fails_while_help_succeeds(capsys):
    assert cli.main([]) == 2
    assert cli.main(["--help"]) == 0
    assert "experiment" in capsys.readouterr().out


def test_the_installed_console_script_lists_the_commands():
    from pathlib import Path
    from shutil import which

    script = which("mmil") or str(Path(sys.executable).with_name("mmil"))
    if not Path(script).exists():
        pytest.skip("the mmil console script is not installed (pip install -e . installs it)")
    out = subprocess.run([script, "--help"], capture_output=True, text=True, check=True).stdout
    assert "usage: mmil COMMAND" in out and "serve" in out
