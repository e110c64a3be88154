"""Wilson score interval and mean/spread against closed-form and published values."""

from __future__ import annotations

import math

import pytest

from mmil.errors import ConfigError
from mmil.evaluation.stats import (
    Z_95,
    mean_and_spread,
    paired_difference_interval,
    wilson_interval,
)


def _score_statistic(p: float, successes: int, trials: int) -> float:
    # The Wilson interval is the set of p whose score test |p_hat - p| / se(p) stays below z.
    return abs(successes / trials - p) / math.sqrt(p * (1 - p) / trials)


def test_zero_of_fifteen_has_closed_form_upper_bound():
    lo, hi = wilson_interval(0, 15)
    assert lo == 0.0
    assert hi == pytest.approx(Z_95**2 / (15 + Z_95**2), abs=1e-12)
    assert hi == pytest.approx(0.2039, abs=1e-4)


def test_fifteen_of_fifteen_mirrors_zero_of_fifteen():
    lo, hi = wilson_interval(15, 15)
    assert hi == 1.0
    assert lo == pytest.approx(1 - wilson_interval(0, 15)[1], abs=1e-12)
    assert lo == pytest.approx(0.7961, abs=1e-4)


@pytest.mark.parametrize(
    ("k", "n", "expected"),
    [
        (13, 15, (0.6212, 0.9626)),  # the paper's 86.7 %
        (7, 15, (0.2481, 0.6988)),
        (5, 10, (0.2366, 0.7634)),  # textbook value for 5/10
    ],
)
def test_interval_matches_published_values(k, n, expected):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(expected[0], abs=1e-4)
    assert hi == pytest.approx(expected[1], abs=1e-4)


@pytest.mark.parametrize(("k", "n"), [(1, 15), (8, 15), (14, 15), (3, 7)])
def test_bounds_are_where_the_score_test_reaches_z(k, n):
    lo, hi = wilson_interval(k, n)
    assert _score_statistic(lo, k, n) == pytest.approx(Z_95, rel=1e-9)
    assert _score_statistic(hi, k, n) == pytest.approx(Z_95, rel=1e-9)
    assert lo < k / n < hi


def test_no_trials_gives_uninformative_interval():
    assert wilson_interval(0, 0) == (0.0, 1.0)


@pytest.mark.parametrize(("k", "n"), [(-1, 5), (6, 5), (0, -1)])
def test_raises_if_counts_are_impossible(k, n):
    with pytest.raises(ConfigError, match="successes"):
        wilson_interval(k, n)


def test_mean_and_spread_uses_sample_standard_deviation():
    mean, spread = mean_and_spread([0.6, 0.8, 1.0])
    assert mean == pytest.approx(0.8)
    assert spread == pytest.approx(0.2)
    assert mean_and_spread([0.5]) == (0.5, 0.0)
    with pytest.raises(ConfigError):
        mean_and_spread([])


def test_paired_difference_matches_the_bonett_price_formula():
    # 30 trials: 10 both, 12 only A, 1 only B, 7 neither.
    diff, lo, hi = paired_difference_interval(10, 12, 1, 7)
    p12, p21 = 13 / 32, 2 / 32
    half = Z_95 * math.sqrt((p12 + p21 - (p12 - p21) ** 2) / 32)
    assert diff == pytest.approx(11 / 30)
    assert (lo, hi) == pytest.approx((p12 - p21 - half, p12 - p21 + half))


def test_paired_difference_is_antisymmetric_and_stays_in_range():
    d, lo, hi = paired_difference_interval(3, 5, 9, 13)
    d2, lo2, hi2 = paired_difference_interval(3, 9, 5, 13)
    assert (d, lo, hi) == pytest.approx((-d2, -hi2, -lo2))
    assert paired_difference_interval(0, 30, 0, 0)[2] == 1.0
    assert paired_difference_interval(0, 0, 30, 0)[1] == -1.0


def test_paired_difference_of_identical_outcomes_keeps_a_width():
    d, lo, hi = paired_difference_interval(15, 0, 0, 15)
    assert d == 0.0 and lo < -0.05 and hi > 0.05


@pytest.mark.parametrize("counts", [(-1, 0, 0, 3), (0, 0, 0, 0)])
def test_paired_difference_raises_on_impossible_counts(counts):
    with pytest.raises(ConfigError, match="pair counts"):
        paired_difference_interval(*counts)
