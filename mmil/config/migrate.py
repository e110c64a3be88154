"""The layouts of a training config file, and the one versioned :func:`migrate` between them.

``RUN_DIR/config.json`` (and the config stored in every checkpoint) has had four layouts
(:data:`CONFIG_FORMAT`): 1 ``{"train": {...}, "policy": {...}}`` before the policy was nested,
2 the flat training fields beside ``"policy"`` before the sections, 3 the sections, 4 the
sections with the test-time tracker ``eval.tracker``
(:meth:`mmil.config.train_config.TrainConfig.to_dict`). :func:`migrate` brings any of them to the
current one, step by step; :func:`flat_layout` gives any of them in the flat one, which run
identities hash (:mod:`mmil.config.identity`) and the checkpoint loader reads.
"""

from __future__ import annotations

from typing import Any

from mmil.config.sections import POLICY_ALIASES, SECTIONS, SHORT_NAMES, short_names
from mmil.errors import ConfigError

#: The layout :meth:`TrainConfig.to_dict` writes (``"format"`` of a config file): 1 the
#: ``{"train": ..., "policy": ...}`` files of runs before the policy was nested, 2 the flat
#: training fields beside ``"policy"``, 3 the sections, 4 the same with ``eval.tracker`` (the
#: test-time tracker, ``auto`` by default). :func:`migrate` reads each.
CONFIG_FORMAT = 4


def flatten_sections(data: dict[str, Any]) -> dict[str, Any]:
    """A format-3 dict in the flat layout: each section's fields by their short names beside the
    top-level fields (``policy`` kept as it is, ``format`` dropped)."""
    out = {k: v for k, v in data.items() if k not in SECTIONS and k != "format"}
    for name, cls in SECTIONS.items():
        shorts = short_names(cls)
        for key, value in (data.get(name) or {}).items():
            out[shorts.get(key, key)] = value
    return out


def migrate(data: Any) -> dict[str, Any]:
    """A config dict of any layout (:data:`CONFIG_FORMAT`) in the current one, the steps in order:

    1 -> 2: ``{"train": {...}, "policy": {...}}`` (runs before the policy was nested, the
    training dict holding the policy's ``method``, ``views`` and ``crop_size`` too: they must
    agree with the policy's) merges into one dict. 2 -> 3: ``amp`` becomes ``precision`` (bf16
    on, fp32 off), a config without ``aug_same_window`` gets it off and one without ``aug``
    gets ``fractal`` (as those runs were trained), and each field moves into its section.
    3 -> 4: a config without ``eval.tracker`` gets ``train``, the test-time tracker those runs
    were evaluated with (their training tracker), so a resumed or re-exported run keeps it. The
    policy's aliases and unknown keys stay at the top, for :meth:`TrainConfig.from_dict` to take
    or refuse.

    Raises:
        ConfigError: ``data`` is not a dict, its format is unknown, or an old layout's training
            and policy disagree.

    Examples:
        >>> migrate({"steps": 5, "amp": True, "policy": {}})["optim"]
        {'steps': 5, 'precision': 'bf16'}
    """
    if not isinstance(data, dict):
        raise ConfigError(f"a run config must be a JSON object, got {type(data).__name__}")
    data = dict(data)
    fmt = data.pop("format", 1 if set(data) == {"train", "policy"} else 2)
    if fmt not in range(1, CONFIG_FORMAT + 1):
        raise ConfigError(
            f"unknown config format {fmt!r}; valid: 1 to {CONFIG_FORMAT} (a newer mmil wrote it?)"
        )
    if fmt == 1:
        data = _merge_train_and_policy(data)
    if fmt <= 2:
        if "amp" in data and "precision" not in data:
            data["precision"] = "bf16" if data.pop("amp") else "fp32"
        data.setdefault("aug_same_window", False)  # older runs drew one plan per frame
        data.setdefault("aug", "fractal")  # the default when formats 1 and 2 were written
    if fmt <= 3 and "eval_tracker" not in data:
        # Into the section, where the loop below would refuse a second value.
        inner = data.get("eval", {})
        if isinstance(inner, dict) and "tracker" not in inner:
            data["eval"] = {**inner, "tracker": "train"}
    for key in [k for k in data if k in SHORT_NAMES]:
        # A field by its short name (every field of format 2, one of a hand-written file of
        # format 3): into its section, never beside a value the section already has.
        section, name = SHORT_NAMES[key]
        inner = data.get(section, {})
        if not isinstance(inner, dict):
            raise ConfigError(f"TrainConfig.{section} must be a dict, got {inner!r}")
        if name in inner:
            raise ConfigError(
                f"the config gives {key} twice, at the top ({data[key]!r}) and as "
                f"{section}.{name} ({inner[name]!r}); give one"
            )
        data[section] = {**inner, name: data.pop(key)}
    return data


def flat_layout(data: dict[str, Any]) -> dict[str, Any]:
    """A run config dict of any layout (:func:`migrate`) in the flat layout beside its
    ``policy`` (what run identities and the checkpoint loader read): no field is checked, and
    none added but those :func:`migrate` gives an older layout.

    Examples:
        >>> flat_layout({"format": 4, "optim": {"steps": 5}, "policy": {"horizon": 8}})
        {'policy': {'horizon': 8}, 'steps': 5}
        >>> flat_layout({"format": 3, "policy": {}})  # before eval.tracker: the training one
        {'policy': {}, 'eval_tracker': 'train'}
    """
    return flatten_sections(migrate(data))


def _merge_train_and_policy(data: dict[str, Any]) -> dict[str, Any]:
    train, policy = data["train"], data["policy"]
    if not isinstance(train, dict) or not isinstance(policy, dict):
        raise ConfigError("a run config's train and policy must be JSON objects")
    train = dict(train)
    for alias, name in POLICY_ALIASES.items():
        if alias in train:
            value = train.pop(alias)
            if name in policy and _as_list(value) != _as_list(policy[name]):
                raise ConfigError(
                    f"the run config's train.{alias} {value!r} differs from its "
                    f"policy.{name} {policy[name]!r}"
                )
    return {**train, "policy": policy}


def _as_list(value: Any) -> Any:
    return list(value) if isinstance(value, (list, tuple)) else value
