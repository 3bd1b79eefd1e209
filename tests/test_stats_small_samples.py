"""Statistics that fit five seeds: the t-interval, the exact permutation test and the
coverage simulation (repro.report.stats), against scipy and by simulation."""

import math

import numpy as np
import pytest
from scipy import stats as sps

from repro.report import stats


def test_the_t_interval_is_scipys_and_a_constant_cell_is_its_value():
    a = [0.71, 0.66, 0.77, 0.69, 0.74]
    low, high = stats.t_interval(a)
    ref = sps.t.interval(0.95, 4, loc=np.mean(a), scale=sps.sem(a))
    assert (low, high) == pytest.approx(ref)
    assert stats.t_interval([1.0] * 5) == (1.0, 1.0)
    assert all(math.isnan(v) for v in stats.t_interval([0.5]))


@pytest.mark.parametrize("a, b", [([1, 2, 3, 4, 9], [2, 5, 6, 7, 8]), ([0.2, 0.3], [0.9, 0.4])])
def test_the_permutation_test_is_exact_and_equals_scipys(a, b):
    ref = sps.permutation_test(
        (a, b), lambda x, y: np.mean(x) - np.mean(y), permutation_type="independent",
        n_resamples=np.inf, alternative="two-sided",
    )  # fmt: skip
    assert stats.permutation_test(a, b) == pytest.approx(ref.pvalue)


def test_the_permutation_test_enumerates_every_split_of_ten_seeds_against_ten():
    # The most extreme of 184,756 splits: the two groups apart; the split and its mirror.
    p = stats.permutation_test(range(10, 20), range(10))
    assert p == pytest.approx(2 / math.comb(20, 10))
    assert stats.permutation_test([1, 1, 1], [1, 1, 1]) == 1.0


def test_coverage_at_five_seeds_t_interval_holds_percentile_bootstrap_falls_short():
    normal = lambda rng, n: rng.normal(0.7, 0.05, n)  # noqa: E731
    t_cov = stats.coverage(stats.t_interval, normal, 0.7, n=5, trials=4000)
    assert abs(t_cov - 0.95) < 0.015
    boot = lambda v: stats.bootstrap_ci(v, n_resamples=999)  # noqa: E731
    boot_cov = stats.coverage(boot, normal, 0.7, n=5, trials=600)
    assert boot_cov < 0.91  # the percentile bootstrap covers about 85% at n = 5
