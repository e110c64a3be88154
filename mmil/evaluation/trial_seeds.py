"""Per-trial seeds, and the TorchRL transform that hands the env the seed of the next trial.

Trial i of a variant starts from the same state for every checkpoint: :func:`trial_seed` is a
hash of ``(seed, variant, trial)`` rather than ``seed + trial`` so that variants do not share
initial states by accident and neighbouring base seeds do not overlap.

The collector resets sub-envs on its own when an episode ends, so the seed cannot be passed as an
argument of ``reset``; instead each worker's env carries this transform, which writes the seed of
its next queued trial into the reset input under :data:`mmil.keys.EPISODE_SEED` (the sim's
contract) before the base env resets. After the queue runs out it keeps the worker busy with
"spare" seeds whose episodes the rollout discards.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Transform

from mmil.keys import EPISODE_SEED

#: Named sets of initial states (base seeds of :func:`trial_seed`). ``test``: the trials of every
#: reported table (``results/``); ``dev``: the development trials on which settings, betas and
#: recipes are chosen (``results/dev/``), so that the reported trials stay untouched by the
#: choices. The two share no initial state (the seed enters a hash).
TRIAL_SETS: dict[str, int] = {"test": 0, "dev": 1000}


def trial_seed(seed: int, variant: str, trial: int) -> int:
    """Deterministic 31-bit seed of trial ``trial`` of ``variant`` under base seed ``seed``.

    Examples:
        >>> trial_seed(0, "id", 3) == trial_seed(0, "id", 3) != trial_seed(0, "id", 4)
        True
    """
    digest = hashlib.blake2b(f"{seed}/{variant}/{trial}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & 0x7FFFFFFF


class TrialSeeds(Transform):
    """Feed ``seeds[0], seeds[1], ...`` to successive resets, then spare seeds.

    The seed is chosen in ``_reset_env_preprocess`` but only consumed in ``_reset`` (after the
    base env reset), because TorchRL may call the preprocess hook more than once per reset.

    Args:
        seeds: per-episode seeds in the order this worker should run them.
        spare_tag: distinguishes this worker's spare seeds from every trial seed.

    Examples:
        >>> t = TrialSeeds([11, 12], spare_tag="id/w0")
        >>> int(t._reset_env_preprocess(None).get(EPISODE_SEED))
        11
    """

    def __init__(self, seeds: Sequence[int], spare_tag: str) -> None:
        super().__init__(in_keys=[], out_keys=[])
        self.seeds = [int(s) for s in seeds]
        self.spare_tag = spare_tag
        self.count = 0

    def current_seed(self) -> int:
        """The seed the next (or current, before it is consumed) reset uses."""
        if self.count < len(self.seeds):
            return self.seeds[self.count]
        return trial_seed(0, f"spare/{self.spare_tag}", self.count)

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        if tensordict is None:
            batch_size = self.parent.batch_size if self.parent is not None else torch.Size([])
            tensordict = TensorDict(batch_size=batch_size)
        tensordict.set(EPISODE_SEED, torch.tensor(self.current_seed(), dtype=torch.int64))
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        self.count += 1
        return tensordict_reset
