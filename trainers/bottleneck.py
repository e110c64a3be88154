"""A warning when a variational bottleneck collapses to its prior during training.

With the paper's ``vib_beta = 1.0`` (the KL summed over the latent dimensions, added to the
mean-squared noise error) the VIB can find it cheaper to send nothing: the encoder outputs the
prior N(0, I) for every image, the KL falls to ~0, and the cameras behind the bottleneck no
longer reach the policy, which still lowers its diffusion loss from the proprio alone. The pick
VIB rows did: their KL curves and rates are in ``results/overall_pick_bottle_from_shelf.json``
and docs/LAB_NOTES.md ("The VIB baselines at the paper's beta = 1.0"). Nothing in the loss curve
shows it, so :class:`BottleneckWatch` says so in the log, once.
"""

from __future__ import annotations

import logging
from typing import Any

_log = logging.getLogger(__name__)

#: KL (nats per sample, all bottlenecks together) below which the bottleneck passes nothing.
COLLAPSED_KL = 1e-3


class BottleneckWatch:
    """Trainer hook: warn once when ``loss_kl`` stays below ``threshold`` after ``after`` steps.

    Args:
        cameras: the cameras behind the bottleneck (named in the warning).
        beta: the run's ``vib_beta`` (named in the warning).
        threshold: KL under which the bottleneck counts as collapsed.
        after: first step checked (the KL starts high and falls in the first hundred steps).

    Examples:
        >>> from types import SimpleNamespace
        >>> watch = BottleneckWatch(("head",), beta=1.0, after=100)
        >>> watch.on_step(SimpleNamespace(step=50), {"loss_kl": 1e-6})
        >>> watch.warned
        False
        >>> watch.on_step(SimpleNamespace(step=500), {"loss_kl": 1e-6})
        >>> watch.warned
        True
    """

    def __init__(
        self,
        cameras: tuple[str, ...],
        beta: float,
        threshold: float = COLLAPSED_KL,
        after: int = 500,
    ) -> None:
        self.cameras = cameras
        self.beta = beta
        self.threshold = threshold
        self.after = after
        self.warned = False

    def on_step(self, trainer: Any, metrics: dict[str, float]) -> None:
        kl = metrics.get("loss_kl")
        if self.warned or kl is None or trainer.step < self.after or kl >= self.threshold:
            return
        self.warned = True
        _log.warning(
            "the variational bottleneck of %s has collapsed to its prior (KL %.1e nats at step "
            "%d): those cameras no longer reach the policy. A smaller beta may let them through "
            "(now %g: --policy-vib-beta in mmil.train, --set policy.vib_beta=... in mmil.experiment; "
            "on the built-in pick task beta 1/128 collapsed too, and so did beta 1 with the KL "
            "annealed in over 1,500 steps, --vib-warmup: docs/LAB_NOTES.md)",
            ", ".join(self.cameras),
            kl,
            trainer.step,
            self.beta,
        )
