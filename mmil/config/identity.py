"""What identifies a run: the fields that do not change what it learns, and the two checks built
on them.

- ``--resume`` refuses a checkpoint of another config: :func:`config_identity` (everything but
  :data:`RESUMABLE_FIELDS`);
- ``python -m mmil.experiment`` names each run after :func:`run_identity`, a hash of everything
  but :data:`OPERATIONAL_FIELDS`, so a finished run is found again and never retrained.

Both leave out fields at their :data:`NEUTRAL_VALUES` (fields added after runs were written, at
the value those runs were trained with), which is how a new option keeps every committed record
and run directory valid.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Any

from mmil.config.migrate import flat_layout
from mmil.config.sections import RESUME, SECTIONS, short_names
from mmil.config.train_config import (
    POLICY_FIELDS_FROM_TRAINING,
    TrainConfig,
    task_policy_defaults,
)
from mmil.policies.config import NEUTRAL, PolicyConfig

#: Fields of older run configs that a newer field replaced (``amp`` -> ``precision``).
LEGACY_FIELDS: tuple[str, ...] = ("amp",)


def _flat_fields(cls: type) -> list[tuple[str, dataclasses.Field]]:
    """``(name, field)`` of ``cls`` in the flat layout: a training config's section fields by
    their short names (:mod:`mmil.config.sections`), in declaration order."""
    if cls is not TrainConfig:
        return [(f.name, f) for f in dataclasses.fields(cls)]
    out = [(f.name, f) for f in dataclasses.fields(cls) if f.name not in SECTIONS]
    for section in SECTIONS.values():
        shorts = short_names(section)
        out += [(shorts[f.name], f) for f in dataclasses.fields(section)]
    return out


def _fields(cls: type, key: str, *values: str) -> tuple[str, ...]:
    """Flat names of the fields of ``cls`` whose metadata gives ``key`` one of ``values``."""
    return tuple(name for name, f in _flat_fields(cls) if f.metadata.get(key) in values)


def _neutral(cls: type) -> dict[str, Any]:
    return {name: f.metadata[NEUTRAL] for name, f in _flat_fields(cls) if NEUTRAL in f.metadata}


# The field lists below are read from the fields' metadata (mmil.config.sections.RESUME,
# NEUTRAL), where each field is declared, by the fields' flat names; they keep their names for
# the code that reads them.
#: Fields that may change on ``--resume`` without making the checkpoint "from another config".
RESUMABLE_FIELDS: tuple[str, ...] = _fields(TrainConfig, RESUME, "free", "learning")
#: Resumable fields that still change what is learned, so they stay in a run's identity: the
#: step count sets the learning-rate schedule, the precision the arithmetic (a resume may change
#: them: a run continued to more steps, checkpoints float32 whatever the precision).
RESUMABLE_LEARNING_FIELDS: tuple[str, ...] = _fields(TrainConfig, RESUME, "learning")
#: Fields that do not change what a run learns: where results go, how often to log, checkpoint
#: or evaluate, and on which device and threads. Out of every run identity, free on resume.
OPERATIONAL_FIELDS: tuple[str, ...] = _fields(TrainConfig, RESUME, "free")
#: Training fields added after runs and records were first written (``results/``, run
#: directories), with the value that reproduces how those runs were trained: at that value a
#: field counts as absent, so adding it neither orphans a record nor refuses a resume; any
#: other value is part of the run.
NEUTRAL_VALUES: dict[str, Any] = _neutral(TrainConfig)
#: :data:`NEUTRAL_VALUES` of the policy config: policy fields added after runs were written.
POLICY_NEUTRAL_VALUES: dict[str, Any] = _neutral(PolicyConfig)


def _without_neutral_policy(policy: dict[str, Any] | None) -> dict[str, Any] | None:
    """``policy`` without the fields at their :data:`POLICY_NEUTRAL_VALUES`.

    Examples:
        >>> _without_neutral_policy({"head": "diffusion", "horizon": 16})
        {'horizon': 16}
        >>> _without_neutral_policy({"head": "flow"})
        {'head': 'flow'}
    """
    if policy is None:
        return None
    return {
        k: v
        for k, v in policy.items()
        if not (k in POLICY_NEUTRAL_VALUES and v == POLICY_NEUTRAL_VALUES[k])
    }


def identity_fields(train: dict[str, Any], *, resume: bool) -> dict[str, Any]:
    """The training fields of ``train`` (a flat training dict) that make the run what it is.

    The one definition both checks read: ``resume=True`` is what a resumed checkpoint must
    match (:func:`config_identity`: everything but :data:`RESUMABLE_FIELDS`), ``resume=False``
    what names a run (:func:`mmil.config.identity.run_identity`: everything but
    :data:`OPERATIONAL_FIELDS`). Both leave out fields at their :data:`NEUTRAL_VALUES` and the
    fields of older configs that a newer one replaced (``amp``).

    Examples:
        >>> identity_fields({"seed": 1, "steps": 9, "device": "cpu"}, resume=False)
        {'seed': 1, 'steps': 9}
        >>> identity_fields({"seed": 1, "steps": 9, "detector": "color"}, resume=True)
        {'seed': 1}
    """
    ignored = {*(RESUMABLE_FIELDS if resume else OPERATIONAL_FIELDS), *LEGACY_FIELDS}
    return {
        k: v
        for k, v in train.items()
        if k not in ignored and not (k in NEUTRAL_VALUES and v == NEUTRAL_VALUES[k])
    }


def config_identity(run_dict: dict[str, Any]) -> dict[str, Any]:
    """What a resumed checkpoint's run config must match: the run config dict (any layout, in
    the flat one: :func:`~mmil.config.migrate.flat_layout`) without what may change on
    resume (:func:`identity_fields` with ``resume=True``)."""
    data = flat_layout(run_dict)
    policy = data.pop("policy", None)
    return {**identity_fields(data, resume=True), "policy": _without_neutral_policy(policy)}


def run_identity(config: Any) -> str:
    """Short hash of what decides what is learned: the training fields in their flat layout
    (:meth:`~mmil.config.train_config.TrainConfig.flat_dict`) but those that do not change a run
    (:func:`identity_fields`), the policy preset's hyperparameters, so a
    changed preset is never mistaken for a finished run, and the policy fields set apart from
    the preset (``--set policy.FIELD=VALUE``; none in the committed records' runs)."""
    fields = identity_fields(config.flat_dict(), resume=False)
    policy = PolicyConfig.preset(
        config.preset_name, **task_policy_defaults(config.task, config.preset_name)
    )
    fields["policy_preset"] = preset = _without_neutral_policy(policy.to_dict())
    chosen = _without_neutral_policy(config.policy.to_dict())
    changed = {
        k: v
        for k, v in chosen.items()
        if k not in POLICY_FIELDS_FROM_TRAINING and v != preset.get(k, POLICY_NEUTRAL_VALUES.get(k))
    }
    if changed:
        fields["policy"] = changed
    text = json.dumps(fields, sort_keys=True)
    return hashlib.sha1(text.encode()).hexdigest()[:10]
