"""How a checkpoint is scored, as one config: :class:`EvalConfig`.

:func:`mmil.evaluation.evaluate` takes one (or its fields as keywords), and
``python -m mmil.eval``'s flags are generated from its fields (:func:`add_eval_flags`), so the
library and the command line cannot drift apart. What is scored (the checkpoint and its
variants) and where the report goes (``out``) stay arguments of ``evaluate``; so does a user's
own env factory, which is code, not configuration.

Examples:
    >>> cfg = EvalConfig(episodes=30, seed=1000)
    >>> cfg.replace(num_envs=2).num_envs, cfg.episodes
    (2, 30)
    >>> EvalConfig(noise="loud")
    Traceback (most recent call last):
    ...
    mmil.errors.ConfigError: unknown noise 'loud'. Valid choices: episode, shared
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from typing import Any

from mmil.core.flags import add_dataclass_flags, collect_overrides
from mmil.core.precision import PRECISIONS
from mmil.errors import ConfigError, check_choice, check_fields
from mmil.evaluation.input_masks import INPUT_MASKS
from mmil.evaluation.rollout import BACKENDS
from mmil.keys import check_camera_name
from mmil.policies.actor import NOISE_MODES
from mmil.policies.config import (
    ROLLOUT_FLAGS,
    ROLLOUT_SAMPLERS,
    add_rollout_flags,
    rollout_overrides,
)


def occluded_cameras(spec: str | None) -> tuple[str, ...]:
    """The cameras of an ``occlude`` spec (comma-separated names; None or empty: none).

    Raises:
        ConfigError: a name that cannot name a camera, or one named twice.

    Examples:
        >>> occluded_cameras("in_hand"), occluded_cameras(None)
        (('in_hand',), ())
        >>> occluded_cameras("head,head")
        Traceback (most recent call last):
        ...
        mmil.errors.ConfigError: occlude names camera 'head' twice
    """
    if spec is None:
        return ()
    if not isinstance(spec, str):
        raise ConfigError(f"occlude must be comma-separated camera names, got {spec!r}")
    cameras = tuple(c.strip() for c in spec.split(",") if c.strip())
    for cam in cameras:
        check_camera_name("camera to occlude", cam)
        if cameras.count(cam) > 1:
            raise ConfigError(f"occlude names camera {cam!r} twice")
    return cameras


@dataclass(frozen=True)
class EvalConfig:
    """The trials, the rollout machinery, the policy's rollout settings and the test-time masks
    of one evaluation (module docstring)."""

    episodes: int = 15
    """trials per variant (the paper's protocol is 15)"""
    seed: int = 0
    """base seed of the trials' initial states and of the policy's sampling noise (0: the test
    trials the reported tables use, 1000: the development trials where settings are chosen)"""
    num_envs: int = 1
    """envs stepped together"""
    backend: str = "auto"
    """serial, parallel (one process per env) or auto"""
    videos: int = 0
    """mp4s of the first N trials per variant (with the attention maps of an am policy)"""
    device: str = "cpu"
    """device of the policy: cpu, cuda, cuda:N or auto (cuda if available)"""
    precision: str = "auto"
    """policy arithmetic: auto (bf16 on CUDA, fp32 on CPU, where bf16 measured slower for a
    batch-1 chunk), fp32 or bf16 (weights cast once)"""
    n_action_steps: int | None = None
    """actions executed per predicted chunk (default: the policy's Ta; the flag's docs are
    PolicyConfig's)"""
    num_inference_steps: int | None = None
    """denoising steps per chunk (default: the policy's)"""
    sampler: str | None = None
    """ddim, dpm or euler (the flow head's) (default: the policy's)"""
    noise: str = "episode"
    """sampling noise: episode (each trial its own, from the seed and the trial's seed, so that
    the records do not depend on num_envs and mmil.attribution replays a trial exactly) or
    shared (one generator for all envs, as evaluations before this option)"""
    input_masks: str = "auto"
    """test-time background masks: every pixel outside the task objects and the robot becomes
    black before the policy sees it. auto (tracked for a run trained with --aug mask, else
    none), none, tracked (the run's t=0 detector and tracker online, as on a robot) or gt (the
    simulator's masks, to measure what tracking errors cost)"""
    input_tracker: str | None = None
    """tracker of tracked test-time masks instead of the run's test-time one (its eval.tracker,
    by default flow:rigid for a run trained with the flow tracker): train (its training
    tracker), auto, or a spec (flow, flow:rigid, ...; see mmil.train --tracker); results.json
    records the tracker where it is not the training one"""
    occlude: str | None = None
    """cameras whose images become black before the policy reads them (a covered or failed
    camera; after the test-time masks), comma-separated, e.g. in_hand; default none. results.json
    records them"""
    max_steps: int | None = None
    """episode step limit (default: the task's)"""
    step: int | None = None
    """of a run directory, the checkpoint step to score (default: its policy.pt, else its
    newest checkpoint)"""
    worker_timeout_s: float = 300.0
    """seconds before a silent parallel worker counts as dead"""
    progress: bool = True
    """show a progress bar over the episodes"""

    def __post_init__(self) -> None:
        check_choice("backend", self.backend, BACKENDS)
        check_choice("precision", self.precision, PRECISIONS)
        check_choice("noise", self.noise, NOISE_MODES)
        check_choice("input masks", self.input_masks, INPUT_MASKS)
        if self.sampler is not None:
            check_choice("sampler", self.sampler, ROLLOUT_SAMPLERS)
        occluded_cameras(self.occlude)  # names and repeats; the policy's views at evaluation
        # n_action_steps and num_inference_steps are checked against the policy's ranges when
        # it is loaded (ChunkedActor), which knows them.
        for name in ("episodes", "num_envs"):
            value = getattr(self, name)
            if type(value) is not int or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")
        if self.max_steps is not None and (type(self.max_steps) is not int or self.max_steps < 1):
            raise ConfigError(f"max_steps must be an integer >= 1, got {self.max_steps!r}")
        if type(self.seed) is not int or self.seed < 0:
            raise ConfigError(
                f"seed must be >= 0 (it seeds the envs' numpy generators), got {self.seed!r}"
            )
        for name in ("videos", "step"):
            value = getattr(self, name)
            if value is not None and (type(value) is not int or value < 0):
                raise ConfigError(f"{name} must be an integer >= 0, got {value!r}")

    def replace(self, **changes: Any) -> EvalConfig:
        """A copy with ``changes`` (field names; others raise ConfigError listing the fields)."""
        check_fields(type(self), changes)
        return dataclasses.replace(self, **changes)


#: Fields whose flag is named otherwise (field -> flag without dashes; the policy's rollout
#: fields as in :data:`~mmil.policies.config.ROLLOUT_FLAGS`).
FLAG_NAMES: dict[str, str] = {**ROLLOUT_FLAGS, "worker_timeout_s": "worker_timeout"}
_DEFAULTS = EvalConfig()


def add_eval_flags(parser: argparse.ArgumentParser) -> dict[str, str]:
    """One flag per :class:`EvalConfig` field but ``progress`` (``--episodes``, ``--seed``,
    ``--action-steps``...), typed, documented and checked from the fields; returns
    ``{argparse dest: field}`` for :func:`eval_config_from_args`. The policy's rollout fields
    take their flags from :class:`~mmil.policies.config.PolicyConfig` (its docs, as
    ``python -m mmil.serve`` has them)."""
    add_rollout_flags(parser, "the policy's rollout")
    with_defaults = [
        f.name for f in dataclasses.fields(EvalConfig) if getattr(_DEFAULTS, f.name) is not None
    ]
    return add_dataclass_flags(
        parser,
        EvalConfig,
        renames=FLAG_NAMES,
        skip=("progress", *ROLLOUT_FLAGS),
        choices={
            "backend": BACKENDS,
            "precision": PRECISIONS,
            "noise": NOISE_MODES,
            "input_masks": INPUT_MASKS,
        },
        values={name: getattr(_DEFAULTS, name) for name in with_defaults},
        title="evaluation (EvalConfig)",
    )


def eval_config_from_args(args: argparse.Namespace, dests: dict[str, str]) -> EvalConfig:
    """The :class:`EvalConfig` of parsed :func:`add_eval_flags` flags."""
    return EvalConfig(**collect_overrides(args, dests), **rollout_overrides(args))


__all__ = ["FLAG_NAMES", "EvalConfig", "add_eval_flags", "eval_config_from_args"]
