"""Evaluation records: one per episode, aggregated per variant, saved as ``results.json``.

``results.json`` layout (``EvalResult.to_dict``)::

    {"format": 1, "task": ..., "method": ..., "checkpoint": ..., "weights": ..., "step": ...,
     "seed": ...,
     "variants": [{"name", "episodes", "successes", "rate", "interval": [lo, hi],
                   "mean_length", "records": [{"trial", "seed", "success", "length",
                                               "initial_distance", "reason"}, ...]}, ...]}
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mmil.core.atomic import atomic_write_json
from mmil.errors import CheckpointError

from .stats import wilson_interval

FORMAT_VERSION = 1

# Why an episode failed; ``None`` for a success.
DIVERGED = "diverged"
IK = "ik"
TIMEOUT = "timeout"
TERMINATED = "terminated"
WORKER_DIED = "worker_died"
ENV_ERROR = "env_error"
NON_FINITE = "non_finite_observation"
FAILURE_REASONS: tuple[str, ...] = (
    DIVERGED, IK, TIMEOUT, TERMINATED, WORKER_DIED, ENV_ERROR, NON_FINITE,
)  # fmt: skip


@dataclass(frozen=True)
class EpisodeRecord:
    """Outcome of one evaluation episode (trial ``trial`` of a variant).

    Attributes:
        trial: index of the trial within its variant; the same index always starts from the same
            initial state.
        seed: the per-episode seed passed to the env's reset.
        success: whether the task succeeded.
        length: number of env steps taken.
        initial_distance: robot-target distance at reset (m), ``None`` if the env did not say.
        reason: ``None`` on success, else one of :data:`FAILURE_REASONS`: ``diverged`` (the
            physics blew up), ``ik`` (the IK controller raised an ``IKError``), ``timeout`` (step limit), ``terminated`` (the task's own failure
            condition, e.g. the object fell), ``worker_died``, ``env_error``,
            ``non_finite_observation`` (the env returned NaN or inf in an observation).
        ik_clipped_steps: steps on which the IK controller clipped or held the command.
    """

    trial: int
    seed: int
    success: bool
    length: int
    initial_distance: float | None = None
    reason: str | None = None
    ik_clipped_steps: int = 0


@dataclass
class VariantResult:
    """Episodes of one variant and their summary (rate, Wilson 95 % interval, mean length).

    Examples:
        >>> r = VariantResult("id", [EpisodeRecord(0, 7, True, 40), EpisodeRecord(1, 8, False, 90, reason="timeout")])
        >>> r.successes, r.rate, r.mean_length
        (1, 0.5, 65.0)
    """

    name: str
    records: list[EpisodeRecord] = field(default_factory=list)

    @property
    def episodes(self) -> int:
        return len(self.records)

    @property
    def successes(self) -> int:
        return sum(r.success for r in self.records)

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.records else math.nan

    @property
    def interval(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.episodes)

    @property
    def mean_length(self) -> float:
        return sum(r.length for r in self.records) / self.episodes if self.records else math.nan

    def stratified(self, threshold: float) -> tuple[VariantResult, VariantResult]:
        """Split by initial distance (m): ``(< threshold, >= threshold)``; unknown distances
        drop. A task's threshold is its spec's ``distance_strata`` (:mod:`mmil.envs.task_spec`)."""
        near = [
            r
            for r in self.records
            if r.initial_distance is not None and r.initial_distance < threshold
        ]
        far = [
            r
            for r in self.records
            if r.initial_distance is not None and r.initial_distance >= threshold
        ]
        return VariantResult(f"{self.name}<{threshold}", near), VariantResult(
            f"{self.name}>={threshold}", far
        )

    def to_dict(self) -> dict[str, Any]:
        lo, hi = self.interval
        return {
            "name": self.name,
            "episodes": self.episodes,
            "successes": self.successes,
            "rate": _json_float(self.rate),
            "interval": [lo, hi],
            "mean_length": _json_float(self.mean_length),
            "records": [asdict(r) for r in sorted(self.records, key=lambda r: r.trial)],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VariantResult:
        return cls(data["name"], [EpisodeRecord(**r) for r in data["records"]])

    @classmethod
    def pooled(cls, name: str, results: Iterable[EvalResult]) -> VariantResult:
        """Variant ``name``'s trials of several evaluations together (e.g. one per training
        seed); results without that variant add nothing."""
        return cls(
            name, [r for res in results for v in res.variants if v.name == name for r in v.records]
        )


@dataclass
class EvalResult:
    """All variants of one checkpoint's evaluation.

    Examples:
        >>> res = EvalResult("pick_bottle_from_shelf", "am+aug", [VariantResult("id")])
        >>> EvalResult.from_dict(res.to_dict()).variants[0].name
        'id'
    """

    task: str
    method: str
    variants: list[VariantResult] = field(default_factory=list)
    checkpoint: str = ""
    seed: int = 0
    weights: str = ""
    """The file whose weights were scored (absolute path)."""
    step: int | None = None
    """Gradient steps behind those weights (None if the file does not say)."""
    noise: str = "episode"
    """Where the rollouts' sampling noise came from (``ChunkedActor``'s ``noise``); results
    written before the field existed drew it ``shared`` (what :meth:`from_dict` reads for them)."""
    input_masks: str = "none"
    """The rollouts' test-time background masks (:mod:`mmil.evaluation.input_masks`): none,
    tracked or gt. Written only when not none, so earlier records read as they were."""
    input_tracker: str = ""
    """The tracker of tracked test-time masks when it is not the run's training tracker (the
    run's ``eval.tracker`` or ``--input-tracker``); empty: the training tracker. Written only
    when set."""

    occluded: list[str] = field(default_factory=list)
    """Cameras whose images were one colour before the policy read them (``--occlude``);
    written only when some were."""
    inference: dict[str, Any] = field(default_factory=dict)
    """The actor's ``sampler``, ``num_inference_steps`` and ``n_action_steps`` when the
    evaluation overrode any of the policy's (``--sampler``, ``--inference-steps``,
    ``--action-steps``); empty and not written when it used the policy's own."""

    def variant(self, name: str) -> VariantResult:
        """The result of variant ``name`` (KeyError-compatible ``CheckpointError`` if absent)."""
        for v in self.variants:
            if v.name == name:
                return v
        raise CheckpointError(
            f"no result for variant {name!r}. Valid choices: {', '.join(v.name for v in self.variants)}"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT_VERSION,
            "task": self.task,
            "method": self.method,
            "checkpoint": self.checkpoint,
            "weights": self.weights,
            "step": self.step,
            "seed": self.seed,
            "noise": self.noise,
            **({"input_masks": self.input_masks} if self.input_masks != "none" else {}),
            **({"input_tracker": self.input_tracker} if self.input_tracker else {}),
            **({"occluded": list(self.occluded)} if self.occluded else {}),
            **({"inference": dict(self.inference)} if self.inference else {}),
            "variants": [v.to_dict() for v in self.variants],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EvalResult:
        return cls(
            task=data["task"],
            method=data["method"],
            variants=[VariantResult.from_dict(v) for v in data["variants"]],
            checkpoint=data.get("checkpoint", ""),
            seed=data.get("seed", 0),
            weights=data.get("weights", ""),
            step=data.get("step"),
            noise=data.get("noise", "shared"),
            input_masks=data.get("input_masks", "none"),
            input_tracker=data.get("input_tracker", ""),
            occluded=list(data.get("occluded", [])),
            inference=dict(data.get("inference", {})),
        )

    def save_json(self, path: Path) -> Path:
        """Write ``to_dict()`` to ``path`` atomically (temp file in the same folder + rename)."""
        return atomic_write_json(path, self.to_dict())

    @classmethod
    def load_json(cls, path: Path) -> EvalResult:
        """Read a ``results.json`` written by :meth:`save_json`."""
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise CheckpointError(f"cannot read evaluation results {str(path)!r}: {exc}") from exc


def _json_float(x: float) -> float | None:
    # JSON has no NaN; an empty variant reports null.
    return None if math.isnan(x) else x
