"""The training objective as a TorchRL ``LossModule``.

TorchRL's ``DiffusionBCLoss`` does not fit: it calls its actor's score network directly on a flat
``"observation"`` (so an image encoder in front is skipped), uses a fixed linear-beta DDPM and
knows nothing of normalisation or of a KL term. This module keeps TorchRL's loss interface
(``forward(tensordict) -> TensorDict`` of ``loss_*`` entries, ``in_keys``/``out_keys``) and
delegates the computation to :meth:`DiffusionPolicy.compute_loss`.
"""

from __future__ import annotations

from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import LossModule

from mmil.keys import ACTION, observation_keys
from mmil.policies.policy import DiffusionPolicy


class DiffusionLoss(LossModule):
    """Epsilon MSE over the whole horizon + ``kl_weight * config.vib_beta`` * KL of the VIBs.

    Key contract (batch size [B])::

        in:  ("observation", cam, "rgb") uint8 [B, To, 3, h, w] for cam in config.views,
             ("observation", "proprio") float32 [B, To, P], "action" float32 [B, Tp, 7]
        out: "loss" (what to backpropagate), "loss_diffusion", "loss_kl"   float32 []

    Args:
        policy: the policy whose parameters are trained (held as a regular submodule: behaviour
            cloning needs no target networks, so no functional copy is made).

    Attributes:
        kl_weight: factor on ``vib_beta``, 1 unless a trainer anneals the KL in (it sets it
            before each step, :func:`mmil.trainers.optim.kl_weight`).

    Examples:
        >>> from mmil.policies import PolicyConfig
        >>> loss_fn = DiffusionLoss(DiffusionPolicy(PolicyConfig.preset("smoke")))
        >>> loss_fn.out_keys
        ['loss', 'loss_diffusion', 'loss_kl']
    """

    def __init__(self, policy: DiffusionPolicy) -> None:
        super().__init__()
        self.policy = policy
        self.kl_weight = 1.0

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # No value estimator in behaviour cloning; LossModule requires the hook.
        pass

    @property
    def in_keys(self) -> list:
        return [*observation_keys(self.policy.config.views), ACTION]

    @property
    def out_keys(self) -> list[str]:
        return ["loss", "loss_diffusion", "loss_kl"]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Batch (see the key contract) -> TensorDict of scalar losses."""
        return self.policy.compute_loss(tensordict, kl_weight=self.kl_weight)
