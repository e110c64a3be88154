"""Evaluation of trained policies: collector rollouts, statistics, reports, videos, attribution.

Modules: ``stats`` (Wilson interval), ``seeds`` and ``trial_seeds`` (paired initial states),
``episodes`` and ``rollout`` (collector-driven trials), ``results`` (records, ``results.json``),
``report`` (Markdown, PNG), ``video`` (mp4), ``gradcam`` (pixel attribution), ``paper`` (the
paper's numbers). The command lines are :mod:`mmil.eval`, :mod:`mmil.attribution` and
:mod:`mmil.experiment`.
"""

from .results import FAILURE_REASONS, EpisodeRecord, EvalResult, VariantResult
from .rollout import RolloutConfig, run_variant
from .seeds import trial_seed
from .stats import mean_and_spread, wilson_interval

__all__ = [
    "FAILURE_REASONS",
    "EpisodeRecord",
    "EvalResult",
    "RolloutConfig",
    "VariantResult",
    "mean_and_spread",
    "run_variant",
    "trial_seed",
    "wilson_interval",
]
