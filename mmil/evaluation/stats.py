"""Binomial confidence intervals for success rates.

Fifteen trials per environment (the paper's protocol) leave a wide uncertainty; the Wilson score
interval is used because, unlike the normal (Wald) interval, it stays inside [0, 1] and does not
collapse to a point at 0/n or n/n.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from mmil.errors import ConfigError

#: Two-sided 95 % standard-normal quantile.
Z_95 = 1.959963984540054


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Args:
        successes: number of successful trials, ``0 <= successes <= trials``.
        trials: number of trials; 0 gives the uninformative interval (0, 1).
        z: standard-normal quantile of the confidence level (1.96 for 95 %).

    Returns:
        ``(lo, hi)`` with ``0 <= lo <= successes / trials <= hi <= 1``.

    Raises:
        ConfigError: negative counts, more successes than trials, or ``z <= 0``.

    Examples:
        >>> lo, hi = wilson_interval(0, 15)
        >>> round(lo, 4), round(hi, 4)
        (0.0, 0.2039)
    """
    if trials < 0 or successes < 0 or successes > trials:
        raise ConfigError(
            f"need 0 <= successes <= trials, got successes={successes}, trials={trials}"
        )
    if z <= 0:
        raise ConfigError(f"z must be positive, got {z}")
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    denom = 1.0 + z2 / trials
    centre = (p + z2 / (2 * trials)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials))
    # The closed form is exact at 0/n and n/n, but rounding can leave 1e-17 outside [0, 1].
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == trials else min(1.0, centre + half)
    return lo, hi


def mean_and_spread(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for fewer than two values) of ``values``.

    Raises:
        ConfigError: ``values`` is empty.

    Examples:
        >>> mean, spread = mean_and_spread([0.8, 1.0])
        >>> round(mean, 3), round(spread, 3)
        (0.9, 0.141)
    """
    if not values:
        raise ConfigError("mean_and_spread needs at least one value, got none")
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, 0.0
    var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
    return mean, math.sqrt(var)


def paired_difference_interval(
    both: int, only_a: int, only_b: int, neither: int, z: float = Z_95
) -> tuple[float, float, float]:
    """Difference of two success rates measured on the same trials, with its 95 % interval.

    Trial ``i`` of method A and trial ``i`` of method B start from the same state, so their
    outcomes are paired and only the discordant trials carry the difference. The interval is the
    adjusted Wald interval of D. G. Bonett and R. M. Price ("Adjusted Wald confidence interval for
    a difference of binomial proportions based on paired data", Journal of Educational and
    Behavioral Statistics 37, 2012): one pseudo-trial added to each discordant cell, which keeps
    its coverage near 95 % at 30 trials and, unlike Newcombe's hybrid score interval, never
    collapses to a point when the two methods agree on every trial.

    Args:
        both: trials both methods solved.
        only_a: trials only A solved.
        only_b: trials only B solved.
        neither: trials neither solved.
        z: standard-normal quantile of the confidence level.

    Returns:
        ``(difference, lo, hi)``: rate of A minus rate of B (as measured) and its interval,
        clipped to [-1, 1].

    Raises:
        ConfigError: a negative count or no trials at all.

    Examples:
        >>> d, lo, hi = paired_difference_interval(10, 12, 1, 7)
        >>> round(d, 3), round(lo, 3), round(hi, 3)
        (0.367, 0.139, 0.549)
        >>> [round(x, 3) for x in paired_difference_interval(15, 0, 0, 15)]
        [0.0, -0.087, 0.087]
    """
    counts = (both, only_a, only_b, neither)
    if min(counts) < 0 or sum(counts) == 0:
        raise ConfigError(
            f"need non-negative pair counts with at least one trial, got both={both}, "
            f"only_a={only_a}, only_b={only_b}, neither={neither}"
        )
    if z <= 0:
        raise ConfigError(f"z must be positive, got {z}")
    n = sum(counts)
    p_a_only, p_b_only = (only_a + 1) / (n + 2), (only_b + 1) / (n + 2)
    centre = p_a_only - p_b_only
    half = z * math.sqrt((p_a_only + p_b_only - centre**2) / (n + 2))
    return (only_a - only_b) / n, max(-1.0, centre - half), min(1.0, centre + half)


#: Resamples of :func:`seed_bootstrap_interval` (fixed, with a fixed generator seed, so that a
#: table regenerated from the same records reads the same).
BOOTSTRAP_RESAMPLES = 4000


def seed_bootstrap_interval(
    pairs_by_seed: Sequence[Sequence[tuple[bool, bool]]],
    resamples: int = BOOTSTRAP_RESAMPLES,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Difference of two success rates over training seeds and paired trials, with an interval
    that counts the spread between training runs, not only the trials' noise.

    Each element of ``pairs_by_seed`` is one training seed: its paired trial outcomes
    ``(a succeeded, b succeeded)``. A two-stage (hierarchical) bootstrap resamples the seeds
    with replacement, then the paired trials within each drawn seed, and takes the percentile
    interval of the pooled difference (the "cases bootstrap" of clustered data: A. C. Davison
    and D. V. Hinkley, *Bootstrap Methods and their Application*, 1997, sec. 3.8; R. Agarwal
    et al., "Deep Reinforcement Learning at the Edge of the Statistical Precipice", NeurIPS 2021,
    bootstrap over runs). Where one training seed moves a row by 30 points, the interval is
    that wide; :func:`paired_difference_interval` over the pooled trials would not be.

    With two seeds the outer stage has three distinct draws, so the interval is rough (and, as
    any bootstrap over few clusters, somewhat too narrow); one seed measures no spread between
    runs at all, and the function refuses it.

    Returns:
        ``(difference, lo, hi)``: pooled rate of A minus rate of B (as measured) and the interval.

    Raises:
        ConfigError: fewer than two seeds, a seed without trials, or a bad ``level``/``resamples``.

    Examples:
        >>> same = [[(True, False)] * 9 + [(True, True)]] * 2
        >>> d, lo, hi = seed_bootstrap_interval(same)
        >>> round(d, 2), lo <= 0.9 <= hi
        (0.9, True)
        >>> d, lo, hi = seed_bootstrap_interval([[(True, False)] * 10, [(False, False)] * 10])
        >>> round(d, 2), lo <= 0.0
        (0.5, True)
    """
    import numpy as np

    if len(pairs_by_seed) < 2:
        raise ConfigError(
            f"a seed-level interval needs at least two training seeds, got {len(pairs_by_seed)}"
        )
    if any(len(p) == 0 for p in pairs_by_seed):
        raise ConfigError("every training seed needs at least one paired trial")
    if not 0 < level < 1 or resamples < 100:
        raise ConfigError(f"need 0 < level < 1 and resamples >= 100, got {level}, {resamples}")
    rng = np.random.default_rng(seed)
    diffs = [np.asarray(p, dtype=np.float64) @ np.array([1.0, -1.0]) for p in pairs_by_seed]
    sizes = np.array([len(d) for d in diffs], dtype=np.float64)
    # Inner stage: per seed, `resamples` bootstrap sums of its paired differences.
    sums = np.stack(
        [rng.multinomial(len(d), np.full(len(d), 1 / len(d)), size=resamples) @ d for d in diffs]
    )  # [seeds, resamples]
    k = len(diffs)
    drawn = rng.integers(0, k, size=(resamples, k))  # outer stage: seeds with replacement
    # A seed drawn twice gets two independent inner replicates, not one counted twice.
    inner = rng.integers(0, resamples, size=(resamples, k))
    pooled = sums[drawn, inner].sum(1) / sizes[drawn].sum(1)
    alpha = (1 - level) / 2
    lo, hi = np.quantile(pooled, [alpha, 1 - alpha])
    total = float(sum(d.sum() for d in diffs) / sizes.sum())
    return total, float(lo), float(hi)
