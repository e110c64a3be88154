"""Load what an evaluation needs from a checkpoint: the EMA policy, its task, views and crop.

Accepted ``checkpoint`` paths:

- a training run directory (``RUN_DIR/config.json`` + ``RUN_DIR/checkpoints/``, written by
  ``python -m mmil.train``; :mod:`mmil.config.layout`): with ``step=N`` the **EMA** weights of
  ``checkpoints/step_N.pt``; else ``RUN_DIR/policy.pt``, the EMA policy the trainer exports at
  the end, when it exists; else the newest checkpoint's EMA weights (mid-training). Exactly that
  file is scored: a damaged one is an error, never replaced by an older step;
- one ``RUN_DIR/checkpoints/step_*.pt`` file of such a run;
- a policy file written by :func:`mmil.policies.save_policy`; its task and image size come from
  ``PolicyConfig.extra`` (keys ``task``, ``image_size``) or from the caller.

:class:`LoadedCheckpoint` names the file (``weights``) and ``step`` it holds, which
``results.json`` records.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from mmil.config import layout
from mmil.config.migrate import flat_layout
from mmil.config.sections import rollout_tracker
from mmil.errors import CheckpointError, ConfigError, MmilError
from mmil.keys import CAMERAS
from mmil.policies import DiffusionPolicy, PolicyConfig, read_policy

_log = logging.getLogger(__name__)

_EMA_PREFIX = "module."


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
        weights: the file the weights were read from.
        aug: the augmentation it was trained with (``mask``: its rollouts are masked too).
        detector: the t=0 detector spec of its training masks (for test-time masks).
        tracker: the tracker spec of its training masks.
        rollout_tracker: the tracker spec of its tracked test-time masks
            (:func:`mmil.config.sections.rollout_tracker` of ``eval.tracker``; empty: the
            training tracker, as for every file written before the field existed).
        env: the environment factory it was trained with (``TrainConfig.env``; empty: the
            built-in simulator): evaluation rolls it out there by default.
    """

    policy: DiffusionPolicy
    task: str
    method: str
    image_size: tuple[int, int]
    run_dir: Path
    step: int = -1
    weights: Path | None = None
    aug: str = "none"
    detector: str = "color"
    tracker: str = "flow"
    rollout_tracker: str = ""
    env: str = ""

    def __post_init__(self) -> None:
        self.rollout_tracker = self.rollout_tracker or self.tracker

    @property
    def crop(self) -> tuple[int, int]:
        """(h, w) of the policy's input: the centre crop applied to every camera."""
        return tuple(self.policy.config.image_shape)

    @property
    def views(self) -> tuple[str, ...]:
        return tuple(self.policy.config.views)


def method_label(method: str, aug: str, views: tuple[str, ...] | None = None) -> str:
    """Row label of a run: the policy method plus ``+aug`` when trained with fractal PixMix
    (``"aug"`` alone for an original policy with augmentation, as in the paper's ablation; ``+mask``
    and ``"mask"`` for a run trained on masked backgrounds, ``--aug mask``), plus
    the cameras in brackets when the policy sees only some of the robot's, so that a head-only
    and a two-camera run of the same method do not share a row.

    Examples:
        >>> method_label("am", "fractal"), method_label("original", "fractal")
        ('am+aug', 'aug')
        >>> method_label("am", "mask"), method_label("original", "mask")
        ('am+mask', 'mask')
        >>> method_label("am", "fractal", ("head",)), method_label("am", "none", CAMERAS)
        ('am+aug [head]', 'am')
    """
    word = "mask" if aug == "mask" else "aug"
    label = method if aug == "none" else (word if method == "original" else f"{method}+{word}")
    if views is not None and set(views) != set(CAMERAS):
        label += f" [{','.join(views)}]"
    return label


def _policy_from_training(data: dict[str, Any], path: Path) -> DiffusionPolicy:
    try:
        config = PolicyConfig.from_dict(flat_layout(data["config"])["policy"])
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


def load_for_evaluation(
    checkpoint: str | Path,
    device: str | torch.device = "cpu",
    task: str | None = None,
    image_size: tuple[int, int] | None = None,
    step: int | None = None,
) -> LoadedCheckpoint:
    """Load a run directory, a training checkpoint file or a policy file (see module doc).

    Args:
        checkpoint: the path.
        device: device of the returned policy.
        task: overrides (or, for a bare policy file without notes, supplies) the task.
        image_size: overrides the env image size (H, W).
        step: of a run directory, the checkpoint ``checkpoints/step_<step>.pt`` to load.

    Raises:
        CheckpointError: the path does not exist, is not one of the accepted kinds, the named
            file is damaged, ``step`` names no checkpoint of the run (the message lists those
            there are), or the run's ``config.json`` is invalid.
    """
    path = Path(checkpoint)
    if not path.exists():
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not exist. Valid choices: a training run directory "
            f"(config.json + checkpoints/), a checkpoints/step_*.pt file, or a policy .pt file"
        )
    if step is not None and not path.is_dir():
        raise ConfigError(f"step={step} selects a checkpoint of a run directory, not of {path}")
    if path.is_dir():
        run_dir = path
        train = layout.read_run_config(path).train.flat_dict()  # unknown or ill-typed fields raise
        weights = layout.weights_to_score(path, step)
        try:
            if weights.name == layout.POLICY_FILE:
                policy, saved_step = read_policy(weights)
                step = -1 if saved_step is None else saved_step
                _warn_if_newer_checkpoints(path, saved_step)
            else:
                data = layout.read_training_checkpoint(weights)
                policy, step = _policy_from_training(data, weights), int(data["step"])
        except CheckpointError as exc:
            steps = layout.checkpoint_steps(path)
            raise CheckpointError(
                f"{exc}. Evaluation scores exactly this file; choose another with --step N "
                f"(checkpoints of this run: {', '.join(map(str, steps)) or 'none'})"
            ) from exc
    else:
        weights = path
        try:
            data = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many types for corrupt or foreign files
            raise CheckpointError(f"cannot read checkpoint {str(path)!r}: {exc}") from exc
        if isinstance(data, dict) and "ema" in data and "config" in data:
            data = layout.read_training_checkpoint(path)
            # The nested training config (its task, image size and aug), either layout.
            policy, train, step = (
                _policy_from_training(data, path),
                flat_layout(data["config"]),
                int(data["step"]),
            )
            run_dir = (
                path.parent.parent if path.parent.name == layout.CHECKPOINT_DIR else path.parent
            )
        else:
            policy, saved_step = read_policy(path)
            step = -1 if saved_step is None else saved_step
            train = {
                "method": policy.config.method,
                "aug": policy.config.extra.get("aug", "none"),
                "task": policy.config.extra.get("task"),
                "image_size": policy.config.extra.get("image_size"),
                "detector": policy.config.extra.get("detector", "color"),
                "tracker": policy.config.extra.get("tracker", "flow"),
                "rollout_tracker": policy.config.extra.get("rollout_tracker", ""),
                "env": policy.config.extra.get("env", ""),
            }
            run_dir = path.parent
    if "rollout_tracker" not in train and train.get("aug") == "mask":
        # A run config (a run directory's, a training checkpoint's): its test-time tracker as
        # its policy file notes it (a config of before ``eval.tracker`` reads as the training
        # tracker: mmil.config.migrate).
        train["rollout_tracker"] = rollout_tracker(
            train.get("tracker", "flow"), train.get("eval_tracker", "train")
        )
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
        method=method_label(
            train.get("method", policy.config.method),
            train.get("aug", "none"),
            policy.config.views,
        ),
        image_size=(int(size[0]), int(size[1])),
        run_dir=run_dir,
        step=step,
        weights=weights,
        aug=train.get("aug", "none"),
        detector=train.get("detector", "color"),
        tracker=train.get("tracker", "flow"),
        rollout_tracker=train.get("rollout_tracker", ""),
        env=train.get("env", ""),
    )


def _warn_if_newer_checkpoints(run_dir: Path, exported_step: int | None) -> None:
    """Warn when a run has checkpoints of later steps than its exported ``policy.pt`` (a resumed
    run still training): the exported policy is scored unless ``--step`` names one of them."""
    steps = layout.checkpoint_steps(run_dir)
    if exported_step is not None and steps and steps[-1] > exported_step:
        _log.warning(
            "evaluating %s, the policy exported when training last finished (step %d); the run "
            "has newer checkpoints (steps %s): pass --step N to evaluate one of them",
            run_dir / layout.POLICY_FILE, exported_step, ", ".join(map(str, steps)),
        )  # fmt: skip
