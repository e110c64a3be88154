"""Per-trial seeds: trial i of a variant starts from the same state for every checkpoint.

The seed is a hash of ``(seed, variant, trial)`` rather than ``seed + trial`` so that variants do
not share initial states by accident and neighbouring base seeds do not overlap.
"""

from __future__ import annotations

import hashlib


def trial_seed(seed: int, variant: str, trial: int) -> int:
    """Deterministic 31-bit seed of trial ``trial`` of ``variant`` under base seed ``seed``.

    Examples:
        >>> trial_seed(0, "id", 3) == trial_seed(0, "id", 3) != trial_seed(0, "id", 4)
        True
    """
    digest = hashlib.blake2b(f"{seed}/{variant}/{trial}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") & 0x7FFFFFFF
