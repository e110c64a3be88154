"""Load what an evaluation needs from a checkpoint: the EMA policy, its task, views and crop.

Accepted ``checkpoint`` paths:

- a training run directory (``RUN_DIR/config.json`` + ``RUN_DIR/checkpoints/``, written by
  ``python -m mmil.train``): ``RUN_DIR/policy.pt``, the EMA policy the trainer exports, or
  the newest checkpoint's **EMA** weights when that checkpoint is newer (mid-training);
- one ``RUN_DIR/checkpoints/step_*.pt`` file of such a run;
- a policy file written by :func:`mmil.policies.save_policy`; its task and image size come from
  ``PolicyConfig.extra`` (keys ``task``, ``image_size``) or from the caller.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mmil.errors import CheckpointError, ConfigError, MmilError
from mmil.policies import DiffusionPolicy, PolicyConfig, load_policy

_EMA_PREFIX = "module."
#: The EMA policy a run exports beside its checkpoints (``mmil.trainers.run.POLICY_FILE``).
FINAL_POLICY = "policy.pt"


@dataclass
class LoadedCheckpoint:
    """An evaluable policy and the facts about it that the env and the report need.

    Attributes:
        policy: the policy (EMA weights for training checkpoints), in ``eval()`` mode.
        task: task it was trained on.
        method: row label, e.g. ``"am+aug"`` or ``"original"``.
        image_size: (H, W) the env renders (the training frames' size).
        run_dir: directory the evaluation output goes under by default.
        step: gradient steps of the checkpoint (-1 if unknown).
    """

    policy: DiffusionPolicy
    task: str
    method: str
    image_size: tuple[int, int]
    run_dir: Path
    step: int = -1

    @property
    def crop(self) -> tuple[int, int]:
        """(h, w) of the policy's input: the centre crop applied to every camera."""
        return tuple(self.policy.config.image_shape)

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(self.policy.config.views)


def method_label(method: str, aug: str) -> str:
    """Row label of a run: the policy method plus ``+aug`` when trained with fractal PixMix
    (``"aug"`` alone for an original policy with augmentation, as in the paper's ablation)."""
    if aug == "none":
        return method
    return "aug" if method == "original" else f"{method}+aug"


def _policy_from_training(data: dict[str, Any], path: Path) -> DiffusionPolicy:
    try:
        config = PolicyConfig.from_dict(data["config"]["policy"])
    except (KeyError, TypeError, MmilError) as exc:
        raise CheckpointError(f"{path} holds no valid policy config: {exc}") from exc
    policy = DiffusionPolicy(config)
    ema = data["ema"]
    state = {k[len(_EMA_PREFIX) :]: v for k, v in ema.items() if k.startswith(_EMA_PREFIX)}
    try:
        policy.load_state_dict(state)
        if "normalizer" in data:
            # The normalizer's statistics are fixed, never averaged: take them verbatim.
            policy.normalizer.load_state_dict(data["normalizer"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: EMA weights do not match its config: {exc}") from exc
    return policy


def load_checkpoint(
    checkpoint: str | Path,
    device: str | torch.device = "cpu",
    task: str | None = None,
    image_size: tuple[int, int] | None = None,
) -> LoadedCheckpoint:
    """Load a run directory, a training checkpoint file or a policy file (see module doc).

    Args:
        checkpoint: the path.
        device: device of the returned policy.
        task: overrides (or, for a bare policy file without notes, supplies) the task.
        image_size: overrides the env image size (H, W).

    Raises:
        CheckpointError: the path does not exist, or is not one of the accepted kinds.
    """
    from mmil.trainers import checkpoint as ckpt

    path = Path(checkpoint)
    if not path.exists():
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not exist. Valid choices: a training run directory "
            f"(config.json + checkpoints/), a checkpoints/step_*.pt file, or a policy .pt file"
        )
    step = -1
    if path.is_dir():
        run_dir = path
        exported = path / FINAL_POLICY
        newest = ckpt.list_checkpoints(path)[-1:]
        # The trainer exports the final EMA policy; a resumed run's newer checkpoints win over it.
        if exported.is_file() and all(
            exported.stat().st_mtime >= c.stat().st_mtime for c in newest
        ):
            policy, train = load_policy(exported), ckpt.read_config(path)["train"]
        else:
            data = ckpt.load_latest(path)
            if data is None:
                raise CheckpointError(f"run directory {str(path)!r} has no checkpoint yet")
            policy = _policy_from_training(data, path)
            train, step = data["config"]["train"], int(data["step"])
    else:
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for corrupt or foreign files
            raise CheckpointError(f"cannot read checkpoint {str(path)!r}: {exc}") from exc
        if isinstance(data, dict) and "ema" in data and "config" in data:
            data = ckpt.load_checkpoint_file(path)
            policy, train, step = (
                _policy_from_training(data, path),
                data["config"]["train"],
                int(data["step"]),
            )
            run_dir = path.parent.parent if path.parent.name == ckpt.CHECKPOINT_DIR else path.parent
        else:
            policy = load_policy(path)
            train = {
                "method": policy.config.method,
                "aug": policy.config.extra.get("aug", "none"),
                "task": policy.config.extra.get("task"),
                "image_size": policy.config.extra.get("image_size"),
            }
            run_dir = path.parent
    task = task or train.get("task")
    if task is None:
        raise ConfigError(f"checkpoint {str(path)!r} does not say its task: pass task=...")
    size = image_size or train.get("image_size")
    if size is None:
        raise ConfigError(
            f"checkpoint {str(path)!r} does not say its image size: pass image_size=..."
        )
    policy = policy.to(device).eval()
    return LoadedCheckpoint(
        policy=policy,
        task=task,
        method=method_label(train.get("method", policy.config.method), train.get("aug", "none")),
        image_size=(int(size[0]), int(size[1])),
        run_dir=run_dir,
        step=step,
    )
