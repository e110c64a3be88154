"""The resolved configuration of a run, and the upgrade of older run config files.

A :class:`~mmil.config.train_config.TrainConfig` is resolved once into a :class:`RunConfig`: the policy's
cameras, proprio and action sizes are the dataset's. It is written to ``RUN_DIR/config.json`` as
the nested tree and checked again on ``--resume``; the config files of every earlier layout
still load (:func:`mmil.config.migrate.migrate`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mmil.config.sections import rollout_tracker
from mmil.config.train_config import POLICY_FIELDS_FROM_TRAINING, TrainConfig
from mmil.errors import ConfigError, check_fields
from mmil.keys import ACTION_DIM
from mmil.policies.config import PolicyConfig

# Where the policy fields of POLICY_FIELDS_FROM_TRAINING without a flag of their own come from.
_POLICY_FIELD_SOURCES: dict[str, str] = {
    "image_shape": "--crop-size",
    "proprio_dim": "the dataset's proprio size",
    "action_dim": "the dataset's action size",
    "extra": "the training config (task, image size, aug)",
}


@dataclass
class RunConfig:
    """The resolved configuration of a run: a training config whose policy's cameras, proprio
    and action sizes are the dataset's.

    Examples:
        >>> run = RunConfig.resolve(TrainConfig.preset("smoke"), proprio_dim=9)
        >>> run.policy.image_shape == run.train.crop_size, run.policy.proprio_dim
        (True, 9)
    """

    train: TrainConfig

    def __post_init__(self) -> None:
        if self.train.policy.views is None:
            raise ConfigError(
                "the training config's views are empty (every camera of the dataset): open the "
                "dataset first, which sets them, or give views"
            )

    @property
    def policy(self) -> PolicyConfig:
        """The resolved policy config (``train.policy``)."""
        return self.train.policy

    @classmethod
    def resolve(
        cls,
        train: TrainConfig,
        proprio_dim: int,
        policy_overrides: dict[str, Any] | None = None,
        *,
        action_dim: int = ACTION_DIM,
    ) -> RunConfig:
        """Set the policy's proprio and action sizes to the dataset's, its notes from the
        training config, and ``policy_overrides`` (``--policy-*`` flags) on top.

        Raises:
            ConfigError: ``train.views`` is still empty (a ``dataset_dir`` run's views come from
                the dataset: :func:`mmil.trainers.pipeline.open_training_data` sets them), or a
                policy override names a field the training config sets.
        """
        overrides = dict(policy_overrides or {})
        for name in POLICY_FIELDS_FROM_TRAINING:
            if name in overrides:
                raise ConfigError(
                    f"policy field {name!r} is set by the training config; valid way: "
                    + _POLICY_FIELD_SOURCES.get(name, f"--{name.replace('_', '-')}")
                )
        check_fields(PolicyConfig, overrides)
        policy = dataclasses.replace(
            train.policy,
            proprio_dim=proprio_dim,
            action_dim=action_dim,
            # Notes that make an exported policy file self-describing for mmil.eval.
            extra=_policy_notes(train),
            **overrides,
        )
        return cls(dataclasses.replace(train, policy=policy))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: the nested training config (:meth:`TrainConfig.to_dict`)."""
        return self.train.to_dict()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """Inverse of :meth:`to_dict`; also reads every earlier layout
        (:func:`mmil.config.migrate.migrate`)."""
        return cls(TrainConfig.from_dict(data))


def _policy_notes(train: TrainConfig) -> dict[str, Any]:
    """What a policy file records of its training: task, frame size and augmentation; for a run
    masked at test time (``--aug mask``) also the detector and the trackers of its training
    masks and of its rollouts (``eval.tracker`` resolved; only there, so the policy config of
    every other run stays what it was), and for a run of another simulator its env factory
    (``TrainConfig.env``), where it is evaluated."""
    notes = {
        "task": train.task,
        "image_size": list(train.data.image_size),
        "aug": train.augment.kind,
    }
    if train.augment.kind == "mask":
        tracker = train.augment.tracker
        notes.update(
            detector=train.augment.detector,
            tracker=tracker,
            rollout_tracker=rollout_tracker(tracker, train.eval.tracker),
        )
    if train.data.env:
        notes["env"] = train.data.env
    return notes
