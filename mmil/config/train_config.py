"""Training configuration: one nested config tree, one preset table, no code in configs.

:class:`TrainConfig` is LeRobot's layout: the run's ``task``, ``seed`` and ``preset_name`` at
the top and one self-validating section per concern (:mod:`mmil.config.sections`): ``data``,
``augment``, ``optim``, ``eval``, ``runtime`` and the network's
:class:`mmil.policies.PolicyConfig` as ``policy`` (its ``method``, ``views`` and
``image_shape``, the crop, flag ``--crop-size``, included). Each field is defined once; it is
written ``section.field`` (``--optim.steps``, ``--set augment.p=0.5``) or by its short name
(``--steps``, ``aug_p=0.5``), the flat name runs had before the sections. The presets (smoke,
cpu, paper) are the one table :data:`mmil.core.presets.PRESET_VALUES`. A config is resolved once
into a :class:`mmil.config.resolved.RunConfig` (the policy's cameras, proprio and action sizes
from the dataset), written to ``RUN_DIR/config.json`` as the nested tree (:data:`CONFIG_FORMAT`)
and checked again on ``--resume``; config files of every earlier layout load through the one
:func:`mmil.config.migrate.migrate`.

What identifies a run (the resume check and the experiments' run names) is
:mod:`mmil.config.identity`, a hash of the flat layout (:meth:`TrainConfig.flat_dict`), frozen
so that every committed run keeps its name. Every value can be overridden by a flag
(:mod:`mmil.core.flags`).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmil.config.migrate import CONFIG_FORMAT, flatten_sections, migrate
from mmil.config.sections import (
    POLICY_ALIASES,
    SECTIONS,
    SHORT_NAMES,
    AugmentConfig,
    DataConfig,
    OptimConfig,
    RuntimeConfig,
    TrainEvalConfig,
    short_names,
)
from mmil.core.flags import SECTION, add_dataclass_flags
from mmil.core.presets import PRESET_VALUES, PRESETS
from mmil.envs.task_spec import DEFAULT_TASK, TaskTable
from mmil.errors import ConfigError, check_choice, check_field_types, check_fields
from mmil.keys import CAMERAS, check_camera_name
from mmil.policies.config import PolicyConfig, vib_cameras

#: Fields only a run with image augmentation reads (its masks and PixMix), by their short
#: names: a run trained with ``aug none`` learns the same whatever their values
#: (``mmil.experiment`` leaves them out of its rows without augmentation).
AUG_FIELDS: tuple[str, ...] = tuple(short_names(AugmentConfig).values())[1:]

#: Of :data:`AUG_FIELDS`, those only ``aug mask`` reads (refused with ``aug fractal``).
MASK_ONLY_FIELDS: tuple[str, ...] = ("aug_object_p",)

#: Of :data:`AUG_FIELDS`, those only the background's fractal PixMix reads: a run trained with
#: ``aug mask`` reads the masks' ``detector`` and ``tracker``, and the task pixels' PixMix
#: (:data:`MASK_ONLY_FIELDS`, from a bank of ``num_fractals``).
PIXMIX_FIELDS: tuple[str, ...] = tuple(
    f for f in AUG_FIELDS if f not in ("detector", "tracker", "num_fractals", *MASK_ONLY_FIELDS)
)

#: Fields only a run with a VIB reads (the KL's annealing): ``mmil.experiment`` leaves them out
#: of its rows whose method has none.
VIB_FIELDS: tuple[str, ...] = ("vib_warmup",)


def unread_fields(method: str, aug: str) -> set[str]:
    """Training fields that a run of ``method`` with augmentation ``aug`` never reads
    (:data:`AUG_FIELDS` without augmentation, :data:`VIB_FIELDS` without a VIB): it learns the
    same whatever their values.

    Examples:
        >>> sorted(unread_fields("vib_f", "fractal")), "vib_warmup" in unread_fields("am", "fractal")
        (['aug_object_p'], True)
    """
    aug_unread = {"none": AUG_FIELDS, "mask": PIXMIX_FIELDS, "fractal": MASK_ONLY_FIELDS}.get(
        aug, ()
    )
    return {*aug_unread, *(() if vib_cameras(method) else VIB_FIELDS)}


#: Policy fields with no ``--policy-*`` flag, refused as policy overrides: those of
#: :data:`POLICY_ALIASES` (flags of their own) and what a run takes from its dataset and
#: training config (:meth:`mmil.config.resolved.RunConfig.resolve`).
POLICY_FIELDS_FROM_TRAINING: tuple[str, ...] = (
    "method",
    "views",
    "image_shape",
    "proprio_dim",
    "action_dim",
    "extra",
)


def _section(cls: type) -> Any:
    return dataclasses.field(default_factory=cls, metadata={SECTION: True})


@dataclass
class TrainConfig:
    """Data, augmentation, optimisation, evaluation and runtime settings of one training run,
    and its policy.

    Build it with :meth:`preset` rather than the constructor so that preset values apply. A
    section field reads as ``cfg.optim.steps``; its short name (``cfg.steps``) reads and writes
    the same value.

    Examples:
        >>> cfg = TrainConfig.preset("smoke", steps=3, augment={"p": 0.5})
        >>> cfg.optim.steps, cfg.augment.p, cfg.aug_p, cfg.preset_name, cfg.policy.image_shape
        (3, 0.5, 0.5, 'smoke', (24, 32))
        >>> TrainConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    task: str = DEFAULT_TASK
    """Task to learn: a built-in one (``mmil.envs.TASKS``, demos collected in its ``id`` variant
    and the policy evaluated in the simulator), a task of another simulator's ``env`` (e.g.
    pick-place-v3) or the task named by a dataset of your own (``--data``: nothing collected or
    evaluated)."""
    preset_name: str = "cpu"
    """Preset this config started from (smoke, cpu or paper: the training and policy values of
    mmil.core.presets)."""
    seed: int = 0
    """Seed of python, numpy, torch and the window sampler (each DDP rank adds its rank)."""
    data: DataConfig = _section(DataConfig)
    """The demonstrations (``data.*``: dataset_dir, env, n_demos, image_size)."""
    augment: AugmentConfig = _section(AugmentConfig)
    """The augmentation and its task masks (``augment.*``; short names aug, aug_*,
    num_fractals, detector, tracker)."""
    optim: OptimConfig = _section(OptimConfig)
    """The optimisation (``optim.*``: steps, batch_size, lr, betas, warmup, EMA, precision)."""
    eval: TrainEvalConfig = _section(TrainEvalConfig)
    """The evaluation during and after training (``eval.*``; short names eval_*, final_eval)."""
    runtime: RuntimeConfig = _section(RuntimeConfig)
    """Where and how the run executes (``runtime.*``: checkpoints, logs, device, threads)."""
    policy: PolicyConfig = dataclasses.field(default_factory=lambda: PolicyConfig(views=None))
    """The network: method, views, crop (``image_shape``) and every hyperparameter
    (``--method``, ``--views``, ``--crop-size``, ``--policy-*``); its cameras, proprio and action
    sizes are the dataset's once the run is resolved (:meth:`mmil.config.resolved.RunConfig.resolve`)."""

    def __post_init__(self) -> None:
        for name, cls in SECTIONS.items():
            value = getattr(self, name)
            if isinstance(value, dict):
                check_fields(cls, value)
                object.__setattr__(self, name, cls(**value))
        if isinstance(self.policy, dict):
            self.policy = PolicyConfig.from_dict(self.policy)
        check_field_types(self)
        check_choice("preset", self.preset_name, PRESETS)
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        builtin = not (self.data.dataset_dir or self.data.env)
        if self.policy.views is None and builtin:
            # The simulator's demos, collected with both cameras.
            self.policy = dataclasses.replace(self.policy, views=CAMERAS)
        for cam in self.views:
            if builtin:  # a dataset's (or an env's) cameras are checked when it opens
                check_choice("view", cam, CAMERAS)
        if any(c > i for c, i in zip(self.crop_size, self.data.image_size)):
            raise ConfigError(
                f"crop_size {self.crop_size} exceeds image_size {self.data.image_size}; "
                f"valid crops are at most {self.data.image_size}"
            )
        if self.optim.vib_warmup and not vib_cameras(self.policy.method):
            raise ConfigError(
                f"vib_warmup={self.optim.vib_warmup} anneals the KL of a VIB, and method "
                f"{self.policy.method!r} has none; valid: a VIB method (vib_h, vib_f, vib_hf) "
                "or vib_warmup 0"
            )

    def __getattr__(self, name: str) -> Any:
        # Only called when normal lookup fails: a section field by its short name.
        if name in SHORT_NAMES:
            section, field = SHORT_NAMES[name]
            return getattr(getattr(self, section), field)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in SHORT_NAMES:
            section, field = SHORT_NAMES[name]
            setattr(getattr(self, section), field, value)
        else:
            object.__setattr__(self, name, value)

    @property
    def method(self) -> str:
        """The policy's method (``policy.method``, flag ``--method``)."""
        return self.policy.method

    @property
    def views(self) -> tuple[str, ...]:
        """The policy's cameras (``policy.views``, flag ``--views``); empty while they are left
        to the dataset."""
        return self.policy.views or ()

    @property
    def crop_size(self) -> tuple[int, int]:
        """The random training crop, the policy's input size (``policy.image_shape``, flag
        ``--crop-size``)."""
        return self.policy.image_shape

    @property
    def default_dataset_dir(self) -> Path:
        """Where the embedded default keeps (and collects) its demonstrations."""
        h, w = self.data.image_size
        return Path("data") / f"{self.task}-id-{h}x{w}"

    def resolved_dataset_dir(self) -> Path:
        """``data.dataset_dir`` or :attr:`default_dataset_dir` when it is empty."""
        return Path(self.data.dataset_dir) if self.data.dataset_dir else self.default_dataset_dir

    def resolved_run_dir(self) -> Path:
        """``runtime.run_dir`` or ``runs/<date>-<task>-<method>`` when it is empty (a dataset's
        own task name with characters other than letters, digits, ``.``, ``_`` and ``-``
        replaced)."""
        if self.runtime.run_dir:
            return Path(self.runtime.run_dir)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        task = re.sub(r"[^\w.-]+", "_", self.task).strip("._") or "task"
        return Path("runs") / f"{stamp}-{task}-{self.method}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able nested dict (:data:`CONFIG_FORMAT`; tuples become lists, each section and
        the policy a dict of its own); inverse of :meth:`from_dict`."""
        out: dict[str, Any] = {"format": CONFIG_FORMAT}
        out.update(task=self.task, preset_name=self.preset_name, seed=self.seed)
        for name in SECTIONS:
            out[name] = {
                k: _jsonable(v) for k, v in dataclasses.asdict(getattr(self, name)).items()
            }
        out["policy"] = self.policy.to_dict()
        return out

    def flat_dict(self) -> dict[str, Any]:
        """The training fields in the flat layout of the runs before the sections and the
        policy were nested: each field by its short name, no ``policy``, its ``method``,
        ``views`` and ``image_shape`` (as ``crop_size``) beside the others. Run identities
        (:func:`mmil.config.identity.run_identity`) hash it, so the nesting left every
        committed record's key as it was."""
        flat = flatten_sections(self.to_dict())
        flat.pop("policy")
        flat.update(method=self.method, views=list(self.views), crop_size=list(self.crop_size))
        return flat

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from :meth:`to_dict`'s output or a config file of any earlier layout
        (:func:`mmil.config.migrate.migrate`); unknown fields raise :class:`ConfigError`. A training dict without a
        ``policy`` (the flat layout: ``method``, ``views``, ``crop_size`` beside the others)
        loads with its preset's policy.
        """
        data = migrate(data)
        aliases = _pop_policy_aliases(data)
        _check_top_fields(data)
        if "policy" not in data:
            return cls.preset(data.pop("preset_name", "cpu"), **data, policy=aliases)
        policy = data.pop("policy")
        if not isinstance(policy, dict):
            raise ConfigError(f"TrainConfig.policy must be a dict, got {policy!r}")
        for name in SECTIONS:
            if not isinstance(data.get(name, {}), dict):
                raise ConfigError(f"TrainConfig.{name} must be a dict, got {data[name]!r}")
        return cls(**data, policy=PolicyConfig.from_dict({**policy, **aliases}))

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """The named preset (smoke, cpu or paper) with ``overrides`` applied on top.

        ``overrides`` are fields by their short names (``steps=3``, ``aug_p=0.5``), sections as
        dicts of their fields (``optim={"steps": 3}``), the top-level fields, the policy's
        ``method``, ``views`` and ``crop_size`` (:data:`POLICY_ALIASES`), and ``policy``: a dict
        of policy fields. The policy is the preset's with the task's
        :data:`TASK_POLICY_DEFAULTS` and then those on top.
        """
        check_choice("preset", name, PRESETS)
        overrides = dict(overrides)
        policy = {**_policy_dict(overrides.pop("policy", {})), **_pop_policy_aliases(overrides)}
        check_fields(PolicyConfig, policy)
        values = {k: v for k, v in PRESET_VALUES[name].items() if k != "policy"}
        train = _merge(_nest(values), _nest(overrides))
        train["preset_name"] = name
        task = train.get("task", DEFAULT_TASK)
        size = train["data"].get("image_size", _preset_image_size(name))
        valid = (
            isinstance(size, (tuple, list))
            and len(size) == 2
            and all(type(v) is int and v > 0 for v in size)
        )  # an ill-typed size is refused by the field checks, with its name
        if "image_shape" not in policy and valid and tuple(size) != _preset_image_size(name):
            # The preset's crop is a fraction of its frames (~90 % for cpu): frames of another
            # size (a dataset's, --image-size) get the same fraction, not the same pixels.
            policy["image_shape"] = scaled_crop(name, tuple(size))
        policy = PolicyConfig.preset(
            name, **{"views": None, **task_policy_defaults(task, name), **policy}
        )
        return cls(**train, policy=policy)

    def replace(self, **changes: Any) -> TrainConfig:
        """A copy with ``changes``, given as :meth:`preset` takes them (short names, section
        dicts, top-level fields, the policy aliases and ``policy``, a dict of policy fields).

        Examples:
            >>> cfg = TrainConfig.preset("smoke").replace(method="original", seed=2, steps=7)
            >>> cfg.method, cfg.seed, cfg.optim.steps
            ('original', 2, 7)
        """
        changes = dict(changes)
        policy = {**_policy_dict(changes.pop("policy", {})), **_pop_policy_aliases(changes)}
        check_fields(PolicyConfig, policy)
        nested = _nest(changes)
        sections = {
            name: dataclasses.replace(getattr(self, name), **nested.pop(name))
            for name in SECTIONS
            if nested.get(name)
        }
        return dataclasses.replace(
            self,
            **{k: v for k, v in nested.items() if k not in SECTIONS},
            **sections,
            policy=dataclasses.replace(self.policy, **policy),
        )


_TOP_FIELDS = ("task", "preset_name", "seed")


def add_train_flags(
    parser: argparse.ArgumentParser,
    only: tuple[str, ...],
    *,
    renames: dict[str, str] | None = None,
    values: dict[str, Any] | None = None,
    default_text: str | None = None,
    title: str,
) -> dict[str, str]:
    """Flags of the training fields named (by their short names) in ``only``, in one group, for
    a command that takes a few of them (``mmil.experiment``'s ``--steps``, ``mmil.eval``'s
    ``--seed`` of the trials): each field's type and docs are its own. ``renames`` and
    ``values`` are keyed by the short names. Returns ``{argparse dest: short name}``."""
    renames, values = renames or {}, values or {}
    group = parser.add_argument_group(title)
    dests: dict[str, str] = {}
    wanted = [(None, name, name) for name in only if name in _TOP_FIELDS]
    wanted += [(*SHORT_NAMES[name], name) for name in only if name in SHORT_NAMES]
    unknown = sorted(set(only) - {short for *_, short in wanted})
    if unknown:
        raise ConfigError(f"no training fields {unknown}")
    for section, name, short in wanted:
        cls = TrainConfig if section is None else SECTIONS[section]
        shown = {name: values[short]} if short in values else {}
        added = add_dataclass_flags(
            parser,
            cls,
            only=(name,),
            renames={name: renames.get(short, short)},
            values=shown,
            default_text=default_text,
            group=group,
        )
        dests.update({dest: short for dest in added})
    return dests


def _jsonable(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _check_top_fields(data: dict[str, Any]) -> None:
    """Refuse a key that is neither a top-level field, a section nor ``policy``, listing the
    valid names (the short names of the section fields too)."""
    allowed = {*_TOP_FIELDS, *SECTIONS, "policy"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        valid = sorted({*_TOP_FIELDS, *SHORT_NAMES, *POLICY_ALIASES, *SECTIONS, "policy"})
        raise ConfigError(f"unknown TrainConfig fields {unknown}. Valid fields: {', '.join(valid)}")


def _nest(fields: dict[str, Any]) -> dict[str, Any]:
    """Keywords (short names, section dicts, top-level fields) as the nested tree, every
    section present; an unknown name raises :class:`ConfigError` listing the valid ones."""
    out: dict[str, Any] = {name: {} for name in SECTIONS}
    for key, value in fields.items():
        if key in SECTIONS:
            if not isinstance(value, dict):
                raise ConfigError(f"TrainConfig.{key} must be a dict, got {value!r}")
            check_fields(SECTIONS[key], value)
            out[key].update(value)
        elif key in SHORT_NAMES:
            section, name = SHORT_NAMES[key]
            out[section][name] = value
        elif key in _TOP_FIELDS:
            out[key] = value
        else:
            _check_top_fields({key: value})
    return out


def _merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``, section by section."""
    out = {**base, **{k: v for k, v in top.items() if k not in SECTIONS}}
    for name in SECTIONS:
        out[name] = {**base.get(name, {}), **top.get(name, {})}
    return out


def _preset_image_size(preset: str) -> tuple[int, int]:
    """The frame size of a preset (the field's default where the preset does not set it)."""
    default = DataConfig.__dataclass_fields__["image_size"].default
    return tuple(PRESET_VALUES[preset].get("image_size", default))


def scaled_crop(preset: str, image_size: tuple[int, int]) -> tuple[int, int]:
    """The preset's random crop for frames of ``image_size``: the same fraction of each side as
    the preset's crop of its own frames (at least 1 pixel).

    Examples:
        >>> scaled_crop("cpu", (96, 128)), scaled_crop("cpu", (64, 64)), scaled_crop("cpu", (120, 160))
        ((88, 116), (59, 58), (110, 145))
    """
    own = _preset_image_size(preset)
    crop = PolicyConfig.preset(preset).image_shape
    return tuple(max(1, round(c * s / o)) for c, s, o in zip(crop, image_size, own))


def _policy_dict(policy: Any) -> dict[str, Any]:
    if isinstance(policy, PolicyConfig):
        return policy.to_dict()
    if not isinstance(policy, dict):
        raise ConfigError(f"policy must be a dict of PolicyConfig fields, got {policy!r}")
    return dict(policy)


def _pop_policy_aliases(fields: dict[str, Any]) -> dict[str, Any]:
    """Remove the :data:`POLICY_ALIASES` from ``fields``; return them as policy fields (an
    empty or comma-separated ``views`` as the policy takes it)."""
    out = {}
    for alias, name in POLICY_ALIASES.items():
        if alias in fields:
            value = fields.pop(alias)
            if alias == "views" and value is not None:
                if isinstance(value, str):
                    value = tuple(v for v in value.split(",") if v)
                for cam in value:
                    check_camera_name("view", cam)
                value = tuple(value) or None
            out[name] = value
    return out


#: Task name -> the policy fields its spec recommends over the preset's (cpu and paper, whose
#: horizon is 16) unless a ``--policy-*`` flag sets them: each task spec's ``policy_overrides``
#: (:mod:`mmil.envs.task_spec`; why place runs 15 actions per chunk is in its module), a live view.
TASK_POLICY_DEFAULTS = TaskTable(lambda spec: spec.policy_overrides)


def task_policy_defaults(task: str, preset: str) -> dict[str, Any]:
    """The :data:`TASK_POLICY_DEFAULTS` of ``task`` for ``preset`` (none for ``smoke``, whose
    horizon of 8 has room for at most 7 actions per chunk)."""
    if preset == "smoke":
        return {}
    return dict(TASK_POLICY_DEFAULTS.get(task, {}))
