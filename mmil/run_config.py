"""Training configuration: one typed dataclass per concern, three presets, no code in configs.

:class:`TrainConfig` holds everything about data, optimisation, logging and evaluation; the
network itself is described by :class:`mmil.policies.PolicyConfig` (built from the same preset
name, with ``method``, ``views`` and the crop size taken from the training config). Both are
resolved once into a :class:`RunConfig`, written to ``RUN_DIR/config.json`` and checked again on
``--resume``.

Presets (every value can be overridden by a flag, see :mod:`mmil.trainers.flags`):

- ``smoke``: seconds; tiny images, a handful of steps. For tests.
- ``cpu``: the embedded default (``python -m mmil.train``). Budgeted in gradient steps from
  docs/CALIBRATION.md's calibration (a plain image DP reached 78 % after 2,668 steps at 96x128 on this
  2-core CPU): 3,000 steps of batch 64 with ~90 % random crops, AdamW 3e-4, 100 warm-up steps,
  EMA max decay 0.999. PixMix runs online on each sampled batch: with the fused C kernel of
  :mod:`mmil.transforms.pixmix` it costs a small share of a step (``benchmarks/train.py``).
- ``paper``: the paper's Table I for a GPU: ResNet18-GN, 320x240 frames with 288x216 random crops,
  To/Ta/Tp 2/8/16, lr 1e-4, wd 1e-6, DDPM 100 / DDIM 8, batch 64, 500 warm-up steps,
  EMA max decay 0.9999.
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmil.errors import ConfigError, check_choice, check_field_types, check_fields
from mmil.keys import ACTION_DIM, CAMERAS, check_camera_name
from mmil.policies.config import METHODS, PolicyConfig
from mmil.precision import PRECISIONS

PRESETS: tuple[str, ...] = ("smoke", "cpu", "paper")
AUGMENTATIONS: tuple[str, ...] = ("none", "fractal")
AUG_MODES: tuple[str, ...] = ("offline", "online")
LOGGERS: tuple[str, ...] = ("csv", "tensorboard")
DEFAULT_TASK = "pick_bottle_from_shelf"

_TUPLE_FIELDS = ("views", "image_size", "crop_size", "betas")
#: Fields of older run configs that a newer field replaced (``amp`` -> ``precision``).
_LEGACY_FIELDS: tuple[str, ...] = ("amp",)

#: Policy fields the training config sets (:meth:`RunConfig.resolve`), so no ``--policy-*`` flag.
POLICY_FIELDS_FROM_TRAINING: tuple[str, ...] = (
    "method",
    "views",
    "image_shape",
    "proprio_dim",
    "action_dim",
    "extra",
)

# Where the policy fields of POLICY_FIELDS_FROM_TRAINING without a flag of their own come from.
_POLICY_FIELD_SOURCES: dict[str, str] = {
    "image_shape": "--crop-size",
    "proprio_dim": "the dataset's proprio size",
    "action_dim": "the dataset's action size",
    "extra": "the training config (task, image size, aug)",
}

#: Fields that may change on ``--resume`` without making the checkpoint "from another config".
RESUMABLE_FIELDS: tuple[str, ...] = (
    "steps",
    "checkpoint_every",
    "keep_checkpoints",
    "log_every",
    "eval_every",
    "eval_episodes",
    "eval_variants",
    "eval_seed",
    "final_eval",
    "device",
    "precision",
    "num_threads",
    "num_workers",
    "run_dir",
    "logger",
    "progress",
)


@dataclass
class TrainConfig:
    """Data, optimisation, logging and evaluation settings of one training run.

    Build it with :meth:`preset` rather than the constructor so that preset values apply.

    Examples:
        >>> cfg = TrainConfig.preset("smoke", steps=3)
        >>> cfg.steps, cfg.preset_name, cfg.method
        (3, 'smoke', 'am')
        >>> TrainConfig.from_dict(cfg.to_dict()) == cfg
        True
    """

    task: str = DEFAULT_TASK
    """Task to learn: a built-in one (``mmil.envs.TASKS``, demos collected in its ``id`` variant
    and the policy evaluated in the simulator) or the task named by a dataset of your own
    (``--data``: nothing collected or evaluated)."""
    method: str = "am"
    """Policy variant: original, vib_h, vib_f, vib_hf or am (the paper's proposal)."""
    aug: str = "fractal"
    """Image augmentation of non-task regions: none or fractal (masked fractal PixMix)."""
    aug_mode: str = "online"
    """Where fractal PixMix runs: online (fresh PixMix on every sampled batch, fused C kernel on
    CPU) or offline (K augmented copies written once beside the demos and one picked per sample;
    every sample gathers all K copies, so it is not cheaper than online here)."""
    aug_copies: int = 4
    """Augmented copies per frame written by the offline mode."""
    aug_p: float = 1.0
    """Probability that a frame is PixMixed at all (the others stay as recorded)."""
    aug_same_window: bool = True
    """Give both frames of an observation window the same PixMix plan (ops, levels, weights,
    fractal), as the random crop shares its offset; off, each frame draws its own and the
    background changes between two frames 0.1 s apart, which no camera ever shows. Online mode
    only (the offline copies were drawn per frame). Run configs written before this field
    existed load with it off, as they were trained."""
    aug_keep_robot: bool = False
    """Also keep the robot's own pixels (the demos' robot masks) out of PixMix, so the policy
    still sees its gripper; off by default as in the paper (object-only masks), since the
    measured ID success did not differ (README)."""
    num_fractals: int = 256
    """Fractal pictures in the PixMix mixing bank (generated once, cached beside the demos)."""
    detector: str = "color"
    """t=0 detector of the task masks: color (the task's colour prompts), color:PROMPT[;...],
    gt (simulator ground truth) or package.module:Class (``mmil.transforms.selection``)."""
    tracker: str = "flow"
    """Tracker of the task masks: flow, flow:grabcut, sam2:CHECKPOINT[@CONFIG] or
    package.module:Class (``mmil.transforms.selection``)."""
    views: tuple[str, ...] = ()
    """Cameras the policy sees, comma-separated (proprio always joins); empty: every camera of
    the dataset. Without dataset_dir the demos are the simulator's, whose cameras are
    head,in_hand; with one, the views are checked against the dataset's cameras when it opens."""
    preset_name: str = "cpu"
    """Preset this config started from (smoke, cpu or paper); also selects the policy preset."""
    dataset_dir: str = ""
    """Demonstration directory; empty means data/<task>-id-<H>x<W>, collected if missing."""
    n_demos: int = 50
    """Demonstrations to train on (collected if the default dataset has fewer)."""
    image_size: tuple[int, int] = (96, 128)
    """(H, W) of the recorded camera frames."""
    crop_size: tuple[int, int] = (88, 116)
    """(h, w) of the random training crop (centre crop at evaluation); the policy's input size."""
    steps: int = 3000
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
    ema_power: float = 0.75
    """EMA warm-up power: decay = 1 - (1 + step) ** -power, capped at ema_max_decay."""
    ema_max_decay: float = 0.999
    """Upper bound of the EMA decay."""
    grad_clip: float = 1.0
    """Max global gradient norm (0 disables clipping)."""
    precision: str = "auto"
    """Arithmetic of the forward pass and loss: auto (bf16 on CUDA and on CPUs with AMX/AVX512
    bfloat16, else fp32), fp32, or bf16 (autocast; weights, optimiser state and EMA stay
    float32, so checkpoints load under either). See mmil.precision."""
    checkpoint_every: int = 250
    """Write a checkpoint every N steps (and at the end)."""
    keep_checkpoints: int = 2
    """Checkpoints kept on disk (the newest ones)."""
    log_every: int = 25
    """Log scalars every N steps."""
    eval_every: int = 0
    """Roll the EMA policy out every N steps during training (0: only at the end)."""
    eval_episodes: int = 30
    """Episodes per variant in evaluation."""
    eval_variants: tuple[str, ...] = ()
    """Variants to evaluate at the end (empty: every variant of the task)."""
    eval_seed: int = 0
    """Seed of the evaluation trials' initial states; fixed across runs (not ``seed``) so that
    every training seed and method is compared on the same trials."""
    final_eval: bool = True
    """Evaluate on every variant after training."""
    seed: int = 0
    """Seed of python, numpy, torch and the window sampler (each DDP rank adds its rank)."""
    device: str = "auto"
    """Torch device: auto (cuda if available), cpu, cuda, cuda:N."""
    num_threads: int = 0
    """torch intra-op threads on CPU; 0: adaptive, every core while the machine is quiet and
    fewer while other processes hold some (mmil.threads; a shared 2-core CPU otherwise slows
    training 10x or more). Fix it for bit-exact reruns on a busy machine."""
    num_workers: int = 0
    """Batches prepared ahead in background threads by the replay buffer (0: none; on a 2-core
    CPU a prefetch thread only competes with the training threads)."""
    run_dir: str = ""
    """Run directory; empty means runs/<date>-<task>-<method>."""
    logger: str = "csv"
    """Scalar logger: csv or tensorboard (needs the tensorboard package)."""
    progress: bool = True
    """Show tqdm progress bars."""

    def __post_init__(self) -> None:
        for name in _TUPLE_FIELDS + ("eval_variants",):
            value = getattr(self, name)
            if isinstance(value, str):
                value = tuple(v for v in value.split(",") if v)
            setattr(self, name, tuple(value))
        check_field_types(self)
        check_choice("method", self.method, METHODS)
        check_choice("aug", self.aug, AUGMENTATIONS)
        check_choice("aug mode", self.aug_mode, AUG_MODES)
        check_choice("preset", self.preset_name, PRESETS)
        check_choice("logger", self.logger, LOGGERS)
        check_choice("precision", self.precision, PRECISIONS)
        if not self.views and not self.dataset_dir:
            self.views = CAMERAS  # the simulator's demos, collected with both cameras
        if len(set(self.views)) != len(self.views):
            raise ConfigError(f"views must not repeat a camera, got {self.views}")
        for cam in self.views:
            if self.dataset_dir:
                check_camera_name("view", cam)  # the dataset's cameras are checked when it opens
            else:
                check_choice("view", cam, CAMERAS)
        for name in ("image_size", "crop_size", "betas"):
            if len(getattr(self, name)) != 2:
                raise ConfigError(f"{name} needs two values, got {getattr(self, name)}")
        if any(c > i for c, i in zip(self.crop_size, self.image_size)):
            raise ConfigError(
                f"crop_size {self.crop_size} exceeds image_size {self.image_size}; "
                f"valid crops are at most {self.image_size}"
            )
        for name in (
            "steps",
            "batch_size",
            "n_demos",
            "checkpoint_every",
            "log_every",
            "num_fractals",
        ):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in (
            "warmup_steps",
            "eval_every",
            "eval_episodes",
            "num_workers",
            "aug_copies",
            "num_threads",
            "seed",
            "eval_seed",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.keep_checkpoints < 1:
            raise ConfigError(f"keep_checkpoints must be >= 1, got {self.keep_checkpoints}")
        if not 0.0 <= self.ema_max_decay < 1.0:
            raise ConfigError(f"ema_max_decay must lie in [0, 1), got {self.ema_max_decay}")
        if not 0.0 <= self.aug_p <= 1.0:
            raise ConfigError(f"aug_p must lie in [0, 1], got {self.aug_p}")
        if self.lr <= 0 or self.grad_clip < 0:
            raise ConfigError(f"lr must be > 0 and grad_clip >= 0, got {self.lr}, {self.grad_clip}")
        if self.weight_decay < 0 or self.ema_power <= 0:
            raise ConfigError(
                f"weight_decay must be >= 0 and ema_power > 0, got {self.weight_decay}, "
                f"{self.ema_power}"
            )
        if not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigError(f"betas must lie in [0, 1), got {self.betas}")
        # Catch method/view/crop combinations the policy refuses before any data work starts
        # (views left to the dataset are checked against its cameras when it opens).
        PolicyConfig.preset(
            self.preset_name,
            method=self.method,
            views=self.views or CAMERAS,
            image_shape=self.crop_size,
        )

    @property
    def default_dataset_dir(self) -> Path:
        """Where the embedded default keeps (and collects) its demonstrations."""
        h, w = self.image_size
        return Path("data") / f"{self.task}-id-{h}x{w}"

    def resolved_dataset_dir(self) -> Path:
        """``dataset_dir`` or :attr:`default_dataset_dir` when it is empty."""
        return Path(self.dataset_dir) if self.dataset_dir else self.default_dataset_dir

    def resolved_run_dir(self) -> Path:
        """``run_dir`` or ``runs/<date>-<task>-<method>`` when it is empty (a dataset's own task
        name with characters other than letters, digits, ``.``, ``_`` and ``-`` replaced)."""
        if self.run_dir:
            return Path(self.run_dir)
        stamp = time.strftime("%Y%m%d-%H%M%S")
        task = re.sub(r"[^\w.-]+", "_", self.task).strip("._") or "task"
        return Path("runs") / f"{stamp}-{task}-{self.method}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples become lists); inverse of :meth:`from_dict`."""
        out = dataclasses.asdict(self)
        for name in _TUPLE_FIELDS + ("eval_variants",):
            out[name] = list(out[name])
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from :meth:`to_dict`'s output; unknown fields raise :class:`ConfigError`.

        Configs written before ``precision`` existed carry ``amp`` (bf16 autocast on CUDA only);
        they load with ``precision`` = bf16 (amp on) or fp32 (amp off); configs written before
        ``aug_same_window`` existed load with it off.
        """
        data = dict(data)
        if "amp" in data and "precision" not in data:
            data["precision"] = "bf16" if data.pop("amp") else "fp32"
        data.setdefault("aug_same_window", False)  # older runs drew one plan per frame
        check_fields(cls, data)
        return cls(**data)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """The named preset (smoke, cpu or paper) with ``overrides`` applied on top."""
        check_choice("preset", name, PRESETS)
        check_fields(cls, overrides)
        return cls(**{**_PRESET_VALUES[name], **overrides, "preset_name": name})


# Only the differences from the dataclass defaults (which are the cpu preset).
_PRESET_VALUES: dict[str, dict[str, Any]] = {
    "smoke": dict(
        n_demos=2,
        image_size=(28, 36),
        crop_size=(24, 32),
        steps=4,
        batch_size=4,
        warmup_steps=1,
        checkpoint_every=2,
        log_every=1,
        eval_episodes=1,
        aug_copies=1,
        num_fractals=8,
        num_workers=0,
        num_threads=1,  # tiny tensors: a second thread only oversubscribes a busy test machine
    ),
    "cpu": dict(),
    "paper": dict(
        image_size=(240, 320),
        crop_size=(216, 288),
        steps=100_000,
        lr=1e-4,
        warmup_steps=500,
        ema_max_decay=0.9999,
        checkpoint_every=5000,
        log_every=100,
        eval_episodes=15,
        num_workers=2,
    ),
}


@dataclass
class RunConfig:
    """The resolved configuration of a run: training settings plus the policy's hyperparameters.

    Examples:
        >>> run = RunConfig.resolve(TrainConfig.preset("smoke"), proprio_dim=9)
        >>> run.policy.image_shape == run.train.crop_size, run.policy.proprio_dim
        (True, 9)
    """

    train: TrainConfig
    policy: PolicyConfig

    @classmethod
    def resolve(
        cls,
        train: TrainConfig,
        proprio_dim: int,
        policy_overrides: dict[str, Any] | None = None,
        *,
        action_dim: int = ACTION_DIM,
    ) -> RunConfig:
        """Build the policy config from the same preset, the training views/method/crop and the
        dataset's proprio and action sizes.

        Raises:
            ConfigError: ``train.views`` is still empty (a ``dataset_dir`` run's views come from
                the dataset: :func:`mmil.trainers.pipeline.open_training_data` sets them), or a
                policy override names a field the training config sets.
        """
        if not train.views:
            raise ConfigError(
                "the training config's views are empty (every camera of the dataset): open the "
                "dataset first, which sets them, or give views"
            )
        overrides = dict(policy_overrides or {})
        for name in POLICY_FIELDS_FROM_TRAINING:
            if name in overrides:
                raise ConfigError(
                    f"policy field {name!r} is set by the training config; valid way: "
                    + _POLICY_FIELD_SOURCES.get(name, f"--{name.replace('_', '-')}")
                )
        policy = PolicyConfig.preset(
            train.preset_name,
            method=train.method,
            views=train.views,
            image_shape=train.crop_size,
            proprio_dim=proprio_dim,
            action_dim=action_dim,
            # Notes that make an exported policy file self-describing for mmil.eval.
            extra={"task": train.task, "image_size": list(train.image_size), "aug": train.aug},
            **{**task_policy_defaults(train.task, train.preset_name), **overrides},
        )
        return cls(train=train, policy=policy)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict ``{"train": ..., "policy": ...}``."""
        return {"train": self.train.to_dict(), "policy": self.policy.to_dict()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """Inverse of :meth:`to_dict`."""
        if set(data) != {"train", "policy"}:
            raise ConfigError(f"a run config needs keys train and policy, got {sorted(data)}")
        return cls(TrainConfig.from_dict(data["train"]), PolicyConfig.from_dict(data["policy"]))


#: Policy fields whose best value depends on the task, applied over the preset (cpu and paper,
#: whose horizon is 16) unless a ``--policy-*`` flag sets them.
#:
#: Place runs 15 of its 16 predicted actions per chunk. Measured on one place checkpoint (AM +
#: Aug, cpu preset, trained with Ta = 8) on the same 30 trials per variant: Ta = 8 gave ID 40 %,
#: OOD-floor 20 %, light 40 %, colour 23 %, every failure a timeout at the release (the policy
#: opens for a step, replans, closes again); Ta = 15 gave 86.7 / 90 / 90 / 90 %. Pick keeps the
#: paper's Ta = 8: its default checkpoint gave ID 100 %, distractor 90, shelf 90, light 93.3 %
#: at Ta = 8 against 76.7 / 80 / 60 / 83.3 % at Ta = 15 (reaching for the bottle needs the
#: closed loop). Both in README ("What the default run gives") and ``results/default_*``.
TASK_POLICY_DEFAULTS: dict[str, dict[str, Any]] = {
    "place_banana_on_plate": {"n_action_steps": 15},
}


def task_policy_defaults(task: str, preset: str) -> dict[str, Any]:
    """The :data:`TASK_POLICY_DEFAULTS` of ``task`` for ``preset`` (none for ``smoke``, whose
    horizon of 8 has room for at most 7 actions per chunk)."""
    if preset == "smoke":
        return {}
    return dict(TASK_POLICY_DEFAULTS.get(task, {}))


def config_identity(run_dict: dict[str, Any]) -> dict[str, Any]:
    """A run config dict without :data:`RESUMABLE_FIELDS`: what a resumed checkpoint must match."""
    ignored = (*RESUMABLE_FIELDS, *_LEGACY_FIELDS)
    train = {k: v for k, v in run_dict.get("train", {}).items() if k not in ignored}
    return {**run_dict, "train": train}
