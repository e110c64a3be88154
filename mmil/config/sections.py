"""The sections of a training config: each one a dataclass that validates itself.

:class:`~mmil.config.train_config.TrainConfig` nests them as LeRobot nests its configs:
``data`` (:class:`DataConfig`), ``augment`` (:class:`AugmentConfig`), ``optim``
(:class:`OptimConfig`), ``eval`` (:class:`TrainEvalConfig`), ``runtime`` (:class:`RuntimeConfig`)
and ``policy`` (:class:`mmil.policies.PolicyConfig`). A field is written ``section.field``
(``--augment.p``, ``--set optim.steps=1500``) or by its short name (:data:`ALIAS`: ``--aug-p``,
``--steps``), the flat name every run config, record and flag had before the sections existed;
run identities hash the flat names (:meth:`TrainConfig.flat_dict`), so the sections renamed no
committed run.

What a field says about the run it belongs to is its metadata, declared with it:
:func:`operational` (free on resume, outside every run identity: the whole runtime and eval
sections), :func:`resumable` (free on resume, still names the run), :func:`added` (added after
runs were written; at its neutral value it counts as absent). :mod:`mmil.config.identity`
reads the lists from there. :func:`rollout_tracker` says what a value of ``eval.tracker`` (the
test-time tracker) means for a run, where the policy file's notes and the evaluation read it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from mmil.core.flags import ALIAS
from mmil.core.precision import PRECISIONS
from mmil.errors import ConfigError, check_choice, check_field_types
from mmil.policies.config import NEUTRAL

#: What a field's metadata says about resuming: ``"free"`` for a field that may change on
#: ``--resume`` and names no run (where results go, how often to log, checkpoint or evaluate,
#: device, threads), ``"learning"`` for one that may change on resume but still names the run
#: (the step count sets the schedule, the precision the arithmetic). ``NEUTRAL``
#: (:data:`mmil.policies.config.NEUTRAL`) is the value at which a field added after runs were
#: written counts as absent (the value those runs were trained with), so that adding it
#: orphans no record and refuses no resume.
RESUME = "resume"


def setting(default: Any, *, alias: str | None = None, resume: str | None = None, **meta: Any):
    """A section field: its default, its short name (:data:`ALIAS`) where it differs from the
    field's, and what it says about resuming (:data:`RESUME`)."""
    metadata = dict(meta)
    if alias is not None:
        metadata[ALIAS] = alias
    if resume is not None:
        metadata[RESUME] = resume
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults: give a tuple")
    return dataclasses.field(default=default, metadata=metadata)


def operational(default: Any, *, alias: str | None = None) -> Any:
    """A field free on resume and outside every run identity (see :data:`RESUME`)."""
    return setting(default, alias=alias, resume="free")


def resumable(default: Any, *, alias: str | None = None) -> Any:
    """A field free on resume that still names the run (see :data:`RESUME`)."""
    return setting(default, alias=alias, resume="learning")


def added(default: Any, *, alias: str | None = None) -> Any:
    """A field added after runs were written, neutral at its default (see :data:`RESUME`)."""
    return setting(default, alias=alias, **{NEUTRAL: default})


def operational_added(default: Any, *, alias: str | None = None) -> Any:
    """:func:`operational` and :func:`added` at once."""
    return setting(default, alias=alias, resume="free", **{NEUTRAL: default})


#: ``eval.tracker`` / ``--input-tracker`` words besides a tracker spec (:func:`rollout_tracker`).
TEST_TRACKERS: tuple[str, ...] = ("auto", "train")
#: The test-time tracker ``auto`` gives a run whose training masks were tracked by ``flow``.
RIGID_TRACKER = "flow:rigid"


def rollout_tracker(train_tracker: str, choice: str = "auto") -> str:
    """The tracker spec of a run's tracked test-time masks: ``choice`` (``eval.tracker``) given
    the tracker of its training masks. ``auto``: :data:`RIGID_TRACKER` for the default training
    tracker ``flow``, the training tracker for any other (a SAM 2 or a user's tracker is kept);
    ``train``: the training tracker; anything else is a tracker spec of its own (checked where
    a run starts or an evaluation is asked for:
    :func:`mmil.evaluation.input_masks.check_tracker_choice`).

    Examples:
        >>> rollout_tracker("flow"), rollout_tracker("flow", "train"), rollout_tracker("sam2:t.pt")
        ('flow:rigid', 'flow', 'sam2:t.pt')
        >>> rollout_tracker("flow", "flow:grabcut")
        'flow:grabcut'
    """
    if choice == "train":
        return train_tracker
    if choice == "auto":
        return RIGID_TRACKER if train_tracker == "flow" else train_tracker
    return choice


AUGMENTATIONS: tuple[str, ...] = ("none", "fractal", "mask")
AUG_MODES: tuple[str, ...] = ("offline", "online")
LOGGERS: tuple[str, ...] = ("csv", "tensorboard", "wandb", "mlflow")

_TUPLE_FIELDS = ("image_size", "betas", "variants")


class Section:
    """What every section shares: sequences become tuples and every field is type-checked as
    the section is built (a JSON file's or ``--set``'s ``"steps": "ten"`` is refused then, named
    by its short name, not in the middle of a run)."""

    def __post_init__(self) -> None:
        for name in _TUPLE_FIELDS:
            if hasattr(self, name):
                value = getattr(self, name)
                if isinstance(value, str):
                    value = tuple(v for v in value.split(",") if v)
                setattr(self, name, tuple(value))
        check_field_types(self, owner="TrainConfig", names=short_names(type(self)))
        self.check()

    def check(self) -> None:
        """Refuse values outside the fields' ranges (each section its own)."""

    def _at_least(self, bound: int, *names: str) -> None:
        for name in names:
            if getattr(self, name) < bound:
                raise ConfigError(
                    f"{short_name(type(self), name)} must be >= {bound}, got {getattr(self, name)}"
                )


def short_name(cls: type, name: str) -> str:
    """The short (flat) name of field ``name`` of section ``cls``."""
    return cls.__dataclass_fields__[name].metadata.get(ALIAS, name)


def short_names(cls: type) -> dict[str, str]:
    """``{field: short name}`` of a section's fields."""
    return {f.name: f.metadata.get(ALIAS, f.name) for f in dataclasses.fields(cls)}


@dataclass
class DataConfig(Section):
    """Where the demonstrations come from and how many."""

    dataset_dir: str = ""
    """Demonstration directory; empty means data/<task>-id-<H>x<W>, collected if missing."""
    env: str = added("")
    """Environment factory (package.module:NAME) of another simulator instead of the built-in one,
    e.g. mmil.envs.metaworld:make_env with a Meta-World task: its scripted expert collects the
    missing default demos and the policy is evaluated in it (mmil.evaluation.external)."""
    n_demos: int = 50
    """Demonstrations to train on (collected if the default dataset has fewer)."""
    image_size: tuple[int, int] = (96, 128)
    """(H, W) of the recorded camera frames."""

    def check(self) -> None:
        if len(self.image_size) != 2:
            raise ConfigError(f"image_size needs two values, got {self.image_size}")
        self._at_least(1, "n_demos")


@dataclass
class AugmentConfig(Section):
    """Image augmentation of the non-task regions and the task masks it keeps apart."""

    kind: str = setting("mask", alias="aug")
    """Image augmentation of non-task regions: none, fractal (the paper's masked fractal PixMix)
    or mask (beyond the paper, the default: every pixel outside the task masks and the robot's
    own pixels becomes black, in training and, from masks tracked online, in the rollouts;
    mmil.eval --input-masks). mask is the default since 2026-12-24, chosen on the development
    trials over fractal (docs/LAB_NOTES.md, "Masking becomes the default")."""
    mode: str = setting("online", alias="aug_mode")
    """Where fractal PixMix runs: online (fresh PixMix on every sampled batch, fused C kernel on
    CPU) or offline (K augmented copies written once beside the demos and one picked per sample;
    every sample gathers all K copies, so it is not cheaper than online here)."""
    copies: int = setting(4, alias="aug_copies")
    """Augmented copies per frame written by the offline mode."""
    p: float = setting(1.0, alias="aug_p")
    """Probability that a frame is PixMixed at all (the others stay as recorded)."""
    same_window: bool = setting(True, alias="aug_same_window")
    """Give both frames of an observation window the same PixMix plan (ops, levels, weights,
    fractal), as the random crop shares its offset; off, each frame draws its own and the
    background changes between two frames 0.1 s apart, which no camera ever shows. Online mode
    only (the offline copies were drawn per frame). Run configs written before this field
    existed load with it off, as they were trained."""
    colour_p: float = added(0.0, alias="aug_colour_p")
    """Beyond the paper: probability that a window's non-task pixels also get a random colour
    shift after fractal PixMix (hue rotated over the whole circle, saturation x0.33-3, brightness
    x0.7-1.3; one map per window shared by its cameras, :class:`mmil.transforms.MaskedColourShift`),
    for scenes of strong unseen colours, which PixMix alone does not produce. 0 (default): off,
    the paper's recipe. Needs ``aug fractal`` in the online mode."""
    object_p: float = added(0.0, alias="aug_object_p")
    """Beyond the paper, ``aug mask`` only: probability that a window's task pixels are
    fractal-PixMixed (one plan per window, shared by its frames) before the background is
    filled, so the policy sees the task objects under surfaces it never recorded and must
    rely on their outline and place rather than their texture; for task objects that may look
    different at test time (Meta-World's object_texture factor, docs/METAWORLD.md). The
    robot's own pixels stay as recorded. 0 (default): off."""
    keep_robot: bool = setting(False, alias="aug_keep_robot")
    """Also keep the robot's own pixels (the demos' robot masks) out of PixMix, so the policy
    still sees its gripper; off by default as in the paper (object-only masks), since the
    measured ID success did not differ (docs/LAB_NOTES.md)."""
    num_fractals: int = 256
    """Fractal pictures in the PixMix mixing bank (generated once, cached beside the demos)."""
    detector: str = added("color")
    """t=0 detector of the task masks: color (the task's colour prompts), color:PROMPT[;...],
    gt (simulator ground truth) or package.module:Class (``mmil.transforms.masks.selection``)."""
    tracker: str = added("flow")
    """Tracker of the task masks: flow, flow:OPTION[+OPTION] (grabcut, rigid: part templates, memory),
    sam2:CHECKPOINT[@CONFIG] or package.module:Class (``mmil.transforms.masks.selection``)."""

    def check(self) -> None:
        check_choice("aug", self.kind, AUGMENTATIONS)
        check_choice("aug mode", self.mode, AUG_MODES)
        self._at_least(1, "num_fractals")
        self._at_least(0, "copies")
        if not 0.0 <= self.p <= 1.0:
            raise ConfigError(f"aug_p must lie in [0, 1], got {self.p}")
        if not 0.0 <= self.colour_p <= 1.0:
            raise ConfigError(f"aug_colour_p must lie in [0, 1], got {self.colour_p}")
        if not 0.0 <= self.object_p <= 1.0:
            raise ConfigError(f"aug_object_p must lie in [0, 1], got {self.object_p}")
        if self.object_p > 0 and self.kind != "mask":
            raise ConfigError(
                f"aug_object_p={self.object_p:g} needs aug mask (the task pixels are PixMixed "
                f"and the background filled), got aug {self.kind!r}; valid: aug mask, or "
                f"aug_object_p 0"
            )
        if self.colour_p > 0 and (self.kind, self.mode) != ("fractal", "online"):
            raise ConfigError(
                f"aug_colour_p={self.colour_p:g} needs aug fractal in the online mode (the "
                f"colour shift runs after the online PixMix), got aug {self.kind!r}, aug mode "
                f"{self.mode!r}; valid: aug fractal, aug mode online, or aug_colour_p 0"
            )


@dataclass
class OptimConfig(Section):
    """The optimisation: steps, batch, AdamW, schedule, clipping, arithmetic and the EMA."""

    steps: int = resumable(3000)
    """Total gradient steps."""
    batch_size: int = 64
    """Windows per gradient step and per process (DDP multiplies it by the world size)."""
    lr: float = 3e-4
    """Peak AdamW learning rate."""
    weight_decay: float = 1e-6
    """AdamW weight decay."""
    betas: tuple[float, float] = (0.95, 0.999)
    """AdamW betas."""
    warmup_steps: int = 100
    """Linear warm-up steps before the cosine decay to zero."""
    vib_warmup: int = added(0)
    """Beyond the paper: steps over which the weight of the VIBs' KL rises linearly from 0 to
    ``policy.vib_beta`` (KL annealing, Bowman et al. 2016, against the posterior collapse that the
    paper's constant beta shows here; docs/LAB_NOTES.md). 0: the paper's constant beta. Only the VIB methods
    have a KL to weigh."""
    ema_power: float = 0.75
    """EMA warm-up power: decay = 1 - (1 + step) ** -power, capped at ema_max_decay."""
    ema_max_decay: float = 0.999
    """Upper bound of the EMA decay."""
    grad_clip: float = 1.0
    """Max global gradient norm (0 disables clipping)."""
    precision: str = resumable("auto")
    """Arithmetic of the forward pass and loss: auto (bf16 on CUDA and on CPUs with AMX/AVX512
    bfloat16, else fp32), fp32, or bf16 (autocast; weights, optimiser state and EMA stay
    float32, so checkpoints load under either). See mmil.core.precision."""

    def check(self) -> None:
        check_choice("precision", self.precision, PRECISIONS)
        if len(self.betas) != 2:
            raise ConfigError(f"betas needs two values, got {self.betas}")
        self._at_least(1, "steps", "batch_size")
        self._at_least(0, "warmup_steps", "vib_warmup")
        if not 0.0 <= self.ema_max_decay < 1.0:
            raise ConfigError(f"ema_max_decay must lie in [0, 1), got {self.ema_max_decay}")
        if self.lr <= 0 or self.grad_clip < 0:
            raise ConfigError(f"lr must be > 0 and grad_clip >= 0, got {self.lr}, {self.grad_clip}")
        if self.weight_decay < 0 or self.ema_power <= 0:
            raise ConfigError(
                f"weight_decay must be >= 0 and ema_power > 0, got {self.weight_decay}, "
                f"{self.ema_power}"
            )
        if not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigError(f"betas must lie in [0, 1), got {self.betas}")


@dataclass
class TrainEvalConfig(Section):
    """When and on which trials training rolls its policy out (the final evaluation builds a
    :class:`mmil.evaluation.EvalConfig` from it)."""

    every: int = operational(0, alias="eval_every")
    """Roll the EMA policy out every N steps during training (0: only at the end)."""
    episodes: int = operational(30, alias="eval_episodes")
    """Episodes per variant in evaluation."""
    variants: tuple[str, ...] = operational((), alias="eval_variants")
    """Variants to evaluate at the end (empty: every variant of the task)."""
    seed: int = operational(0, alias="eval_seed")
    """Seed of the evaluation trials' initial states: trial i of a variant starts from the same
    state for every policy evaluated under it, so results pair across runs (training keeps it
    apart from ``seed``, so that every training seed and method meets the same trials)."""
    final: bool = operational(True, alias="final_eval")
    """Evaluate on every variant after training."""
    # Neutral at "train": the test-time tracker of every run written before the field.
    tracker: str = setting("auto", alias="eval_tracker", resume="free", **{NEUTRAL: "train"})
    """Tracker of the test-time masks of a run trained with --aug mask (its evaluations and
    mmil.serve): auto (flow:rigid, the rigid-part tracker, where the training masks came from
    the default flow; the training tracker otherwise), train (the training tracker) or a
    tracker spec (as --tracker). Noted in policy.pt; mmil.eval/serve --input-tracker overrides
    it."""

    def check(self) -> None:
        self._at_least(0, "every", "episodes", "seed")
        # The tracker is checked when a run starts (trainers/run.py), as --tracker is.


@dataclass
class RuntimeConfig(Section):
    """Where a run writes, how often, and on which device and threads: nothing here changes
    what a run learns (every field is free on resume and outside every run identity)."""

    checkpoint_every: int = operational(250)
    """Write a checkpoint every N steps (and at the end)."""
    keep_checkpoints: int = operational(2)
    """Checkpoints kept on disk (the newest ones)."""
    log_every: int = operational(25)
    """Log scalars every N steps."""
    device: str = operational("auto")
    """Torch device: auto (cuda if available), cpu, cuda, cuda:N."""
    num_threads: int = operational(0)
    """torch intra-op threads on CPU; 0: adaptive, every core while the machine is quiet and
    fewer while other processes hold some (mmil.core.threads; a shared 2-core CPU otherwise slows
    training 10x or more). Fix it for bit-exact reruns on a busy machine."""
    num_workers: int = operational(0)
    """Batches prepared ahead in background threads by the replay buffer (0: none; on a 2-core
    CPU a prefetch thread only competes with the training threads)."""
    run_dir: str = operational("")
    """Run directory; empty means runs/<date>-<task>-<method>."""
    logger: str = operational("csv")
    """Scalar logger: csv (always written), or also tensorboard, wandb or mlflow (each needs
    its package: pip install 'mmil[NAME]'; WANDB_MODE=offline, MLFLOW_TRACKING_URI apply)."""
    log_group: str = operational_added("")
    """Group of the tracker's runs (the W&B group, the MLflow experiment); mmil.experiment
    sets <experiment>-<task> for the runs of one grid."""
    progress: bool = operational(True)
    """Show tqdm progress bars."""

    def check(self) -> None:
        check_choice("logger", self.logger, LOGGERS)
        self._at_least(1, "checkpoint_every", "log_every", "keep_checkpoints")
        self._at_least(0, "num_workers", "num_threads")


#: Section name -> its dataclass, in the order of the config tree.
SECTIONS: dict[str, type[Section]] = {
    "data": DataConfig,
    "augment": AugmentConfig,
    "optim": OptimConfig,
    "eval": TrainEvalConfig,
    "runtime": RuntimeConfig,
}

#: Short (flat) name -> (section, field) of every section field.
SHORT_NAMES: dict[str, tuple[str, str]] = {
    short: (section, name)
    for section, cls in SECTIONS.items()
    for name, short in short_names(cls).items()
}

#: Keywords of :meth:`TrainConfig.preset`, :meth:`TrainConfig.replace` and the flat layout
#: (:meth:`TrainConfig.flat_dict`) that name a field of the nested policy: the flags users know
#: (``--method``, ``--views``, ``--crop-size``) -> :class:`PolicyConfig` field.
POLICY_ALIASES: dict[str, str] = {"method": "method", "views": "views", "crop_size": "image_shape"}
