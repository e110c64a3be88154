"""The run directory: its file names, reading its files, and which weights to score.

One run of ``python -m mmil.train`` owns one folder::

    RUN_DIR/config.json                 the resolved RunConfig (the training config, its policy
                                        nested under "policy"), written once
    RUN_DIR/dataset.json                the identity of its demonstrations (episodes, steps,
                                        digest): a resume on other data is refused
    RUN_DIR/checkpoints/step_000250.pt  {"format", "step", "config", policy/ema/optimizer/
                                        scheduler/normalizer state_dicts, "rng"}
    RUN_DIR/checkpoints/latest          name of the newest complete checkpoint
    RUN_DIR/policy.pt                   the EMA policy and its step (mmil.policies.read_policy)
    RUN_DIR/logs/, RUN_DIR/loss.png     CSV/TensorBoard scalars, the loss curve
    RUN_DIR/eval/                       results.json/.md/.png and videos/ of the final weights;
                                        eval/step_000250/ of a periodic evaluation,
                                        eval-step250/ of an experiment's step curve
    RUN_DIR/timing.json                 wall seconds per phase of every training session
                                        (mmil.trainers.timing)
    RUN_DIR/.lock                       held by the one training that writes the run
                                        (mmil.core.locks.LOCK_FILE, as in every locked folder)

Training writes these files (:mod:`mmil.trainers`); evaluation, experiments and attribution read
them through this module alone, so none of them imports the trainer. Which checkpoint is the
newest is decided by its step (the ``latest`` pointer first), never by modification times.
Checkpoints are read with ``torch.load(weights_only=True)``: no pickled code.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import torch

from mmil.config.resolved import RunConfig
from mmil.core.atomic import atomic_write_text
from mmil.errors import CheckpointError, ConfigError

CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
LATEST_FILE = "latest"
POLICY_FILE = "policy.pt"
EVAL_DIR = "eval"
LOG_DIR = "logs"
LOSS_PLOT = "loss.png"
#: Wall time per phase of each training session (:mod:`mmil.trainers.timing`).
TIMING_FILE = "timing.json"
#: The identity of the demonstrations the run trains on (:func:`mmil.data.meta.dataset_identity`).
DATASET_FILE = "dataset.json"

#: Format of the training checkpoint files; bumped whenever their layout changes incompatibly.
CHECKPOINT_FORMAT = 1
#: Entries every training checkpoint holds.
CHECKPOINT_KEYS = ("format", "step", "config", "policy", "ema", "optimizer", "scheduler", "rng")
_NAME = re.compile(r"^step_(\d{6,})\.pt$")


def checkpoint_name(step: int) -> str:
    """File name of the checkpoint after ``step`` gradient steps (``step_000250.pt``)."""
    return f"step_{step:06d}.pt"


def checkpoint_path(run_dir: str | Path, step: int) -> Path:
    """``RUN_DIR/checkpoints/step_<step>.pt`` (whether or not it exists)."""
    return Path(run_dir) / CHECKPOINT_DIR / checkpoint_name(step)


def checkpoint_step(path: str | Path) -> int:
    """The step in a checkpoint's file name (``step_000250.pt`` -> 250)."""
    return int(Path(path).stem.removeprefix("step_"))


def eval_dir(run_dir: str | Path, step: int | None = None) -> Path:
    """``RUN_DIR/eval``, where the final weights' evaluation goes; with ``step``, the folder of
    the periodic evaluation of that step (``RUN_DIR/eval/step_000250``)."""
    folder = Path(run_dir) / EVAL_DIR
    return folder if step is None else folder / checkpoint_name(step).removesuffix(".pt")


def curve_eval_dir(run_dir: str | Path, step: int) -> Path:
    """``RUN_DIR/eval-step<step>``, where ``python -m mmil.experiment --curve-steps`` scores the
    checkpoint of ``step``."""
    return Path(run_dir) / f"{EVAL_DIR}-step{step}"


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Complete checkpoint files of a run, oldest step first (temp files are never listed)."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def checkpoint_steps(run_dir: str | Path) -> list[int]:
    """Steps of the complete checkpoints of a run, oldest first."""
    return [checkpoint_step(p) for p in list_checkpoints(run_dir)]


def checkpoints_newest_first(run_dir: str | Path) -> list[Path]:
    """The checkpoints of a run, the one ``latest`` names first, then by decreasing step."""
    candidates = list(reversed(list_checkpoints(run_dir)))
    pointer = Path(run_dir) / CHECKPOINT_DIR / LATEST_FILE
    if pointer.is_file():
        named = pointer.parent / pointer.read_text().strip()
        if named in candidates:
            candidates.remove(named)
            candidates.insert(0, named)
    return candidates


def write_latest(run_dir: str | Path, step: int) -> None:
    """Point ``RUN_DIR/checkpoints/latest`` at the checkpoint of ``step`` (atomically)."""
    atomic_write_text(Path(run_dir) / CHECKPOINT_DIR / LATEST_FILE, checkpoint_name(step))


def write_config(run_dir: str | Path, config: dict[str, Any]) -> None:
    """Write ``RUN_DIR/config.json`` atomically."""
    atomic_write_text(Path(run_dir) / CONFIG_FILE, json.dumps(config, indent=2, sort_keys=True))


def write_dataset_identity(run_dir: str | Path, identity: dict[str, Any]) -> None:
    """Write ``RUN_DIR/dataset.json`` atomically."""
    atomic_write_text(Path(run_dir) / DATASET_FILE, json.dumps(identity, indent=2, sort_keys=True))


def read_dataset_identity(run_dir: str | Path) -> dict[str, Any] | None:
    """``RUN_DIR/dataset.json``, or None for a run written before mmil recorded it (or whose
    file is unreadable: a resume then records the dataset it finds)."""
    path = Path(run_dir) / DATASET_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    return data if isinstance(data, dict) else None


def read_config(run_dir: str | Path) -> dict[str, Any]:
    """Read ``RUN_DIR/config.json``; a missing or malformed file is a :class:`CheckpointError`."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(
            f"{path} does not exist: {run_dir} is not a training run directory "
            f"(expected {CONFIG_FILE} and {CHECKPOINT_DIR}/ written by python -m mmil.train)"
        )
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckpointError(
            f"{path} is not valid JSON ({exc}); the run directory is corrupt"
        ) from exc


def read_run_config(run_dir: str | Path) -> RunConfig:
    """``RUN_DIR/config.json`` as a validated :class:`~mmil.config.resolved.RunConfig`.

    Raises:
        CheckpointError: the file is missing or malformed, or a field is unknown or of the wrong
            type (the message names the file and the field).
    """
    try:
        return RunConfig.from_dict(read_config(run_dir))
    except (ValueError, TypeError, AttributeError) as exc:  # ConfigError is a ValueError
        raise CheckpointError(
            f"{Path(run_dir) / CONFIG_FILE} is not a valid run config: {exc}"
        ) from exc


def read_config_file(path: str | Path) -> RunConfig:
    """A resolved run config saved as JSON: a run directory's ``config.json`` (a directory is
    read as its ``config.json``) or a copy of one, validated; configs of older runs load too,
    the ``{"train": ..., "policy": ...}`` layout included (:meth:`mmil.config.resolved.RunConfig.from_dict`).

    Raises:
        ConfigError: the file is missing, is not JSON, or is not a valid run config (the
            message names the file and the field).
    """
    path = Path(path)
    if path.is_dir():
        path = path / CONFIG_FILE
    if not path.is_file():
        raise ConfigError(
            f"config file {str(path)!r} does not exist. Valid choices: a run directory or a "
            f"{CONFIG_FILE} written by python -m mmil.train"
        )
    try:
        return RunConfig.from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} is not valid JSON: {exc}") from exc
    except (ValueError, TypeError, AttributeError) as exc:  # ConfigError is a ValueError
        raise ConfigError(f"{path} is not a valid run config: {exc}") from exc


def read_training_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load one ``step_*.pt`` training checkpoint and check its entries and format.

    Raises:
        CheckpointError: the file is damaged, is not a training checkpoint, or has another
            format version.
    """
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, EOFError, UnpicklingError... on damage
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable: {exc}") from exc
    if not isinstance(data, dict) or any(k not in data for k in CHECKPOINT_KEYS):
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(
            f"checkpoint {path} is not a mmil training checkpoint: expected keys "
            f"{', '.join(CHECKPOINT_KEYS)}, found {found}"
        )
    if data["format"] != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} has format {data['format']}; this mmil reads format "
            f"{CHECKPOINT_FORMAT}"
        )
    return data


def weights_to_score(run_dir: str | Path, step: int | None = None) -> Path:
    """The one file of a run that an evaluation scores.

    With ``step``, ``checkpoints/step_<step>.pt``; else ``policy.pt`` (the EMA policy the trainer
    exports when a run finishes) when it exists; else the newest checkpoint (a run still
    training).

    Raises:
        CheckpointError: ``step`` names no checkpoint of the run (the message lists those there
            are), or the run has neither ``policy.pt`` nor a checkpoint.
    """
    run_dir = Path(run_dir)
    if step is not None:
        wanted = checkpoint_path(run_dir, step)
        if wanted not in list_checkpoints(run_dir):
            steps = checkpoint_steps(run_dir)
            raise CheckpointError(
                f"run directory {str(run_dir)!r} has no checkpoint of step {step}. Valid "
                f"choices: {', '.join(map(str, steps)) or 'none (no checkpoint yet)'}"
            )
        return wanted
    exported = run_dir / POLICY_FILE
    if exported.is_file():
        return exported
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(f"run directory {str(run_dir)!r} has no checkpoint yet")
    return found[-1]
