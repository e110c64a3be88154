"""Bad and hostile inputs to every CLI: a clear error on stderr and exit code 2, never a traceback.

Each case runs twice: in-process through the CLI's ``main`` (fast, in the default run) and as
``python -m <module>`` in a subprocess (the real entry point, exit code and streams; marked slow,
about 7 s each on a busy 2-core machine). The classes covered: paths (unwritable, a file for a
folder), types, ranges, damaged data, concurrency (a folder another process writes) and names.
Signals are tested in ``test_train_cli.py`` (SIGTERM/SIGINT checkpoint before exiting).
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from dataclasses import dataclass

import pytest
import torch
from test_data import write

from mmil.config.resolved import RunConfig
from mmil.config.train_config import TrainConfig
from mmil.core.locks import DirectoryLock
from mmil.policies import DiffusionPolicy, PolicyConfig, save_policy

_TESTS = os.path.dirname(os.path.abspath(__file__))
# The subprocesses import the user-code stand-ins of tests/ (_external_envs) as a user's package.
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
       "PYTHONPATH": os.pathsep.join(p for p in (_TESTS, os.environ.get("PYTHONPATH")) if p)}  # fmt: skip
_REACH_KEYS = ("--key-map", "front=observation.head.rgb", "wrist=observation.in_hand.rgb",
               "agent_pos=observation.proprio")  # fmt: skip
SMOKE = ["--preset", "smoke", "--num-threads", "1", "--no-progress", "--no-final-eval"]
NO_CUDA = pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")


@dataclass(frozen=True)
class Case:
    """``python -m module *args`` in ``cwd`` must exit ``code`` with ``message`` on stderr
    (stdout for ``mmil.data verify``'s report); ``{name}`` in args is a path of the workspace."""

    module: str
    args: tuple[str, ...]
    message: str
    code: int = 2
    cwd: str = "{tmp}"
    locked: str | None = None  # a workspace folder held by another writer during the call
    stream: str = "err"


CASES = {
    # mmil.collect
    "collect-out-proc": Case("mmil.collect", ("--out", "/proc/x"), "cannot be created or written"),
    "collect-out-file": Case("mmil.collect", ("--out", "{file}"), "is a file, not a folder"),
    "collect-unwritable-cwd": Case("mmil.collect", (), "cannot be created or written", cwd="/proc"),
    "collect-negative-seed": Case("mmil.collect", ("--seed", "-1"), "seed must be >= 0 (it seeds"),
    "collect-task": Case("mmil.collect", ("--task", "nope"), "unknown task 'nope'. Valid choices"),
    "collect-episodes": Case("mmil.collect", ("--episodes", "0"), "episodes (0)"),
    "collect-image-size": Case("mmil.collect", ("--image-size", "4", "4"), "image_size=(4, 4)"),
    "collect-type": Case("mmil.collect", ("--episodes", "ten"), "invalid int value: 'ten'"),
    "collect-locked": Case(
        "mmil.collect",
        ("--out", "{demos}", "--image-size", "12", "16", "--episodes", "5"),
        "is being written by another process",
        locked="demos",
    ),
    # mmil.train
    "train-run-dir-proc": Case(
        "mmil.train", (*SMOKE, "--run-dir", "/proc/x"), "--run-dir '/proc/x' cannot be created"
    ),
    "train-lr-nan": Case("mmil.train", (*SMOKE, "--lr", "nan"), "lr must be a finite float"),
    "train-method": Case("mmil.train", ("--method", "foo"), "unknown method 'foo'. Valid choices"),
    "train-views": Case("mmil.train", ("--views", "head,wrist"), "unknown view 'wrist'"),
    "train-resume-missing": Case(
        "mmil.train", ("--resume", "{tmp}/nowhere"), "is not a training run directory"
    ),
    "train-resume-ill-typed": Case(
        "mmil.train", ("--resume", "{bad_run}"), "TrainConfig.steps must be an int, got 'ten'"
    ),
    "train-truncated-demos": Case(
        "mmil.train",
        (*SMOKE, "--dataset-dir", "{truncated}", "--aug", "none", "--run-dir", "{tmp}/r"),
        "storage/action.memmap is 100 bytes",
    ),
    "train-locked-run-dir": Case(
        "mmil.train",
        (*SMOKE, "--run-dir", "{run}"),
        "run directory '{run}' is being written by another process",
        locked="run",
    ),
    "train-cuda": Case("mmil.train", (*SMOKE, "--device", "cuda"), "CUDA is not available"),
    # mmil.eval
    "eval-missing": Case(
        "mmil.eval", ("--checkpoint", "{tmp}/nowhere"), "does not exist. Valid choices"
    ),
    "eval-out-proc": Case(
        "mmil.eval", ("--checkpoint", "{policy}", "--out", "/proc/x"), "cannot be created"
    ),
    "eval-max-steps": Case(
        "mmil.eval", ("--checkpoint", "{policy}", "--max-steps", "0"), "max_steps must be"
    ),
    "eval-threads": Case(
        "mmil.eval", ("--checkpoint", "{policy}", "--threads", "-1"), "--threads must be >= 0"
    ),
    "eval-cuda": Case(
        "mmil.eval", ("--checkpoint", "{policy}", "--device", "cuda"), "CUDA is not available"
    ),
    "eval-variant": Case(
        "mmil.eval", ("--checkpoint", "{policy}", "--variants", "nope"), "Valid choices: id"
    ),
    "eval-step": Case(
        "mmil.eval", ("--checkpoint", "{run}", "--step", "7"), "no checkpoint of step 7. Valid"
    ),
    "eval-damaged-step": Case(
        "mmil.eval", ("--checkpoint", "{run}"), "step_000005.pt is corrupt or unreadable"
    ),
    "eval-ill-typed-config": Case(
        "mmil.eval", ("--checkpoint", "{bad_run}"), "TrainConfig.steps must be an int"
    ),
    # mmil.preview
    "preview-task": Case("mmil.preview", ("--task", "nope"), "unknown task 'nope'"),
    "preview-variant": Case("mmil.preview", ("--variant", "nope"), "unknown variant"),
    "preview-out-proc": Case("mmil.preview", ("--out", "/proc/x.png"), "its folder cannot be"),
    "preview-steps": Case("mmil.preview", ("--steps", "-1"), "--steps must be >= 0"),
    # mmil.experiment
    "experiment-set-type": Case(
        "mmil.experiment",
        ("overall", "--task", "pick_bottle_from_shelf", "--preset", "smoke", "--set", "steps=abc"),
        "TrainConfig.steps must be an int, got 'abc'",
    ),
    "experiment-seeds": Case(
        "mmil.experiment",
        ("overall", "--task", "pick_bottle_from_shelf", "--seeds", "a"),
        "--seeds expects comma-separated integers",
    ),
    "experiment-runs-dir": Case(
        "mmil.experiment",
        ("overall", "--task", "pick_bottle_from_shelf", "--preset", "smoke"),
        "--runs-dir 'runs/experiments' cannot be created",
        cwd="/proc",
    ),
    "experiment-task": Case("mmil.experiment", ("overall", "--task", "nope"), "unknown task"),
    # mmil.data
    "data-missing": Case("mmil.data", ("verify", "{tmp}/nowhere"), "meta.json is missing"),
    "data-damaged": Case(
        "mmil.data",
        ("verify", "{truncated}"),
        "damaged: storage/action.memmap is 100 bytes",
        code=1,
        stream="out",
    ),
    "data-repair-locked": Case(
        "mmil.data",
        ("verify", "{demos}", "--repair"),
        "is being written by another process",
        locked="demos",
    ),
    # user code and user envs (issue 32's probes)
    "eval-env-factory-raises": Case(
        "mmil.eval",
        (
            "--checkpoint",
            "{policy}",
            "--env",
            "_external_envs:make_raising",
            "--out",
            "{tmp}/eval-raises",
        ),
        "'_external_envs:make_raising' raised RuntimeError: simulator licence expired",
    ),  # fmt: skip
    "eval-env-blocks": Case(
        "mmil.eval",
        (
            "--checkpoint",
            "{policy}",
            "--env",
            "_external_envs:make_reach_blocking_at_once",
            *_REACH_KEYS,
            "--worker-timeout",
            "1",
            "--out",
            "{tmp}/eval-blocks",
        ),
        "first reset and step took longer than 1 s (--worker-timeout)",
    ),  # fmt: skip
    "eval-out-locked": Case(
        "mmil.eval",
        (
            "--checkpoint",
            "{policy}",
            "--env",
            "_external_envs:make_reach",
            *_REACH_KEYS,
            "--out",
            "{evalout}",
        ),
        "evaluation output folder '{evalout}' is being written by another process",
        locked="evalout",
    ),  # fmt: skip
    "experiment-set-method": Case(
        "mmil.experiment",
        (
            "regions",
            "--task",
            "pick_bottle_from_shelf",
            "--set",
            "method=original",
            "--dry-run",
            "--runs-dir",
            "{tmp}/runs-m",
            "--out",
            "{tmp}/out-m",
        ),
        "method cannot be overridden in an experiment",
    ),  # fmt: skip
    # mmil.attribution
    "attribution-missing": Case(
        "mmil.attribution", ("--checkpoint", "{tmp}/nowhere"), "does not exist"
    ),
    "attribution-out-proc": Case(
        "mmil.attribution", ("--checkpoint", "{policy}", "--out", "/proc/x.png"), "its folder"
    ),
}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> dict[str, str]:
    """The files the cases name: a plain file, datasets, run directories, a policy file (no
    case changes them; what a case writes goes into folders of its own)."""
    tmp_path = tmp_path_factory.mktemp("bad-inputs")
    (tmp_path / "file").write_text("not a folder")
    write(tmp_path / "demos", [3, 2])
    write(tmp_path / "truncated", [3, 2])
    with open(tmp_path / "truncated" / "storage" / "action.memmap", "r+b") as handle:
        handle.truncate(100)
    run_config = RunConfig.resolve(TrainConfig.preset("smoke"), 9).to_dict()
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text(json.dumps(run_config))
    (run / "checkpoints" / "step_000005.pt").write_bytes(b"damaged")
    bad = tmp_path / "bad_run"
    bad.mkdir()
    run_config["optim"]["steps"] = "ten"
    (bad / "config.json").write_text(json.dumps(run_config))
    extra = {"task": "pick_bottle_from_shelf", "image_size": [28, 36]}
    policy = DiffusionPolicy(PolicyConfig.preset("smoke", proprio_dim=9, extra=extra))
    save_policy(tmp_path / "policy.pt", policy)
    (tmp_path / "evalout").mkdir()
    names = ("file", "demos", "truncated", "run", "bad_run", "evalout")
    return {"tmp": str(tmp_path), "policy": str(tmp_path / "policy.pt")} | {
        name: str(tmp_path / name) for name in names
    }


def _cases() -> list:
    return [
        pytest.param(case, id=name, marks=[NO_CUDA] if "cuda" in name else [])
        for name, case in CASES.items()
    ]


def _check(case: Case, code: int, out: str, err: str, workspace: dict[str, str]) -> None:
    shown = out if case.stream == "out" else err
    assert code == case.code, f"exit {code}\nstdout: {out[-2000:]}\nstderr: {err[-2000:]}"
    assert "Traceback" not in err and "Traceback" not in out, err[-3000:]
    assert case.message.format(**workspace) in shown, (
        f"stdout: {out[-2000:]}\nstderr: {err[-2000:]}"
    )
    if case.stream == "err":
        assert "error:" not in out  # errors go to stderr, not into a report on stdout


def _held(case: Case, workspace: dict[str, str]) -> DirectoryLock | None:
    return DirectoryLock(workspace[case.locked], "test holder") if case.locked else None


@pytest.mark.parametrize("case", _cases())
def test_cli_refuses_bad_input_in_process(case, workspace, monkeypatch, capsys):
    monkeypatch.chdir(case.cwd.format(**workspace))
    module = importlib.import_module(case.module)
    if hasattr(module, "__path__"):  # a package: python -m runs its __main__
        module = importlib.import_module(f"{case.module}.__main__")
    main = module.main
    args = [a.format(**workspace) for a in case.args]
    lock = _held(case, workspace)
    try:
        try:
            code = main(args)
        except SystemExit as exc:  # argparse's own refusals
            code = exc.code
    finally:
        if lock is not None:
            lock.release()
    captured = capsys.readouterr()
    _check(case, code, captured.out, captured.err, workspace)


@pytest.mark.slow
@pytest.mark.parametrize("case", _cases())
def test_cli_refuses_bad_input_in_a_subprocess(case, workspace):
    args = [a.format(**workspace) for a in case.args]
    lock = _held(case, workspace)
    try:
        done = subprocess.run(
            [sys.executable, "-m", case.module, *args],
            cwd=case.cwd.format(**workspace),
            env=ENV,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        if lock is not None:
            lock.release()
    _check(case, done.returncode, done.stdout, done.stderr, workspace)
