"""Training checkpoints: resolved config as JSON plus plain state_dicts, written atomically.

Layout of a run directory::

    RUN_DIR/config.json                 the resolved RunConfig (train + policy), written once
    RUN_DIR/checkpoints/step_000250.pt  {"format", "step", "config", policy/ema/optimizer/
                                        scheduler/normalizer state_dicts, "rng"}
    RUN_DIR/checkpoints/latest          name of the newest complete checkpoint

A checkpoint is written to a hidden temp file in the same folder, fsynced, then renamed over its
final name (``os.replace`` is atomic), and only then does ``latest`` move. A process killed at any
moment leaves either the old or the new checkpoint complete, plus at most a stray temp file that
no reader ever opens. Only tensors, numbers, strings, lists and dicts are stored, and files are
read with ``torch.load(weights_only=True)``: no pickled code.
"""

from __future__ import annotations

import json
import logging
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from mmil.trainers.config import RunConfig, config_identity

from mmil.atomic import atomic_write
from mmil.errors import CheckpointConfigError, CheckpointError

FORMAT_VERSION = 1
CONFIG_FILE = "config.json"
CHECKPOINT_DIR = "checkpoints"
LATEST_FILE = "latest"
_log = logging.getLogger(__name__)
_NAME = re.compile(r"^step_(\d{6,})\.pt$")
REQUIRED_KEYS = ("format", "step", "config", "policy", "ema", "optimizer", "scheduler", "rng")


def checkpoint_name(step: int) -> str:
    """File name of the checkpoint after ``step`` gradient steps."""
    return f"step_{step:06d}.pt"


def write_config(run_dir: Path, config: dict[str, Any]) -> None:
    """Write ``RUN_DIR/config.json`` atomically."""
    text = json.dumps(config, indent=2, sort_keys=True).encode()
    atomic_write(run_dir / CONFIG_FILE, lambda f: f.write(text))


def read_config(run_dir: Path) -> dict[str, Any]:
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


def read_run_config(run_dir: Path) -> RunConfig:
    """``RUN_DIR/config.json`` as a validated :class:`RunConfig`.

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


def rng_state() -> dict[str, Any]:
    """Python, numpy and torch (CPU + CUDA) RNG states as plain tensors and tuples."""
    np_state = np.random.get_state(legacy=False)
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy_key": torch.from_numpy(np_state["state"]["key"].astype(np.int64)),
        "numpy_pos": int(np_state["state"]["pos"]),
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Inverse of :func:`rng_state`."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np_state = np.random.get_state(legacy=False)
    np_state["state"]["key"] = state["numpy_key"].numpy().astype(np.uint32)
    np_state["state"]["pos"] = state["numpy_pos"]
    np.random.set_state(np_state)
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run_dir: Path, step: int, payload: dict[str, Any], keep: int = 2) -> Path:
    """Atomically write the checkpoint of ``step``, move ``latest`` to it, prune old ones.

    Args:
        run_dir: the run directory.
        step: gradient steps done.
        payload: everything but ``format`` and ``step`` (see :data:`REQUIRED_KEYS`).
        keep: how many of the newest checkpoints stay on disk.
    """
    folder = Path(run_dir) / CHECKPOINT_DIR
    path = folder / checkpoint_name(step)
    data = {"format": FORMAT_VERSION, "step": int(step), **payload}
    atomic_write(path, lambda f: torch.save(data, f))
    name = path.name.encode()
    atomic_write(folder / LATEST_FILE, lambda f: f.write(name))
    for old in list_checkpoints(run_dir)[:-keep]:
        old.unlink(missing_ok=True)
    return path


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Complete checkpoint files of a run, oldest first (temp files are never listed)."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def load_checkpoint_file(path: Path, config: dict[str, Any] | None = None) -> dict[str, Any]:
    """Load and validate one checkpoint file.

    Args:
        path: a ``step_*.pt`` file.
        config: if given, the run's resolved config (``RunConfig.to_dict()``); a checkpoint
            whose config differs outside the resumable fields raises
            :class:`CheckpointConfigError`.
    """
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, EOFError, UnpicklingError... on damage
        raise CheckpointError(f"checkpoint {path} is corrupt or unreadable: {exc}") from exc
    if not isinstance(data, dict) or any(k not in data for k in REQUIRED_KEYS):
        found = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(
            f"checkpoint {path} is not a mmil training checkpoint: expected keys "
            f"{', '.join(REQUIRED_KEYS)}, found {found}"
        )
    if data["format"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format {data['format']}; this mmil reads format "
            f"{FORMAT_VERSION}"
        )
    if config is not None and config_identity(data["config"]) != config_identity(config):
        diff = config_differences(config_identity(data["config"]), config_identity(config))
        raise CheckpointConfigError(
            f"checkpoint {path} was written by another configuration: {'; '.join(diff)}"
        )
    return data


def config_differences(old: dict[str, Any], new: dict[str, Any], prefix: str = "") -> list[str]:
    """Human-readable ``field: old -> new`` lines between two nested config dicts."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out


def load_latest(run_dir: Path, config: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """The newest valid checkpoint of a run, or None if it has none yet.

    The ``latest`` pointer is tried first; a damaged or missing target falls back to the newest
    file that loads (a checkpoint is only ever damaged by something outside mmil, since writes are
    atomic). A checkpoint from another config is an error, never skipped.
    """
    folder = Path(run_dir) / CHECKPOINT_DIR
    candidates = list(reversed(list_checkpoints(run_dir)))
    pointer = folder / LATEST_FILE
    if pointer.is_file():
        named = folder / pointer.read_text().strip()
        if named in candidates:
            candidates.remove(named)
            candidates.insert(0, named)
    errors = []
    for path in candidates:
        try:
            return load_checkpoint_file(path, config)
        except CheckpointConfigError:
            raise
        except CheckpointError as exc:
            _log.warning("skipping %s", exc)
            errors.append(str(exc))
    if errors:
        raise CheckpointError(f"no loadable checkpoint in {folder}: " + " | ".join(errors))
    return None
