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


def test_the_reported_coverage_is_measured_and_the_t_interval_beats_the_bootstrap():
    c = stats.interval_coverage(5)
    assert abs(c["t_normal"] - 0.95) < 0.015
    assert c["bootstrap_normal"] < c["t_normal"] - 0.05  # about 85% vs 95%
    assert c["bootstrap_skewed"] < c["t_skewed"]


def test_cohens_d_is_shown_only_above_the_pooled_sd_floor():
    # 1.00 vs 0.99 in every seed but one: a pooled SD of ~0.005, d ~ 2; meaningless
    a, b = [1.0] * 5, [0.99, 0.99, 0.99, 0.99, 0.98]
    d, note = stats.cohens_d_shown("success_rate", a, b)
    assert math.isnan(d) and "< floor 0.02" in note
    assert stats.cohens_d(a, b) > 3.5  # what the table showed before: a "large" effect
    a, b = [0.9, 0.8, 0.95, 0.7, 0.85], [0.5, 0.6, 0.4, 0.55, 0.65]
    d, note = stats.cohens_d_shown("success_rate", a, b)
    assert d == pytest.approx(stats.cohens_d(a, b)) and note == ""
    assert stats.pooled_sd(a, b) == pytest.approx(
        math.sqrt((np.var(a, ddof=1) + np.var(b, ddof=1)) / 2)
    )
    # other measures: 1% of the larger mean
    assert stats.d_floor("collision fraction", [100.0, 101], [50.0, 51]) == pytest.approx(1.005)


def test_the_sign_flip_test_enumerates_every_pattern():
    # all five differences positive: only the observed pattern and its mirror are as extreme
    assert stats.sign_flip_test([1.0, 2.0, 3.0, 4.0, 5.0]) == pytest.approx(2 / 32)
    ref = sps.permutation_test(
        ([1.0, -0.5, 2.0, 0.3],), np.mean, permutation_type="samples", n_resamples=np.inf
    )
    assert stats.sign_flip_test([1.0, -0.5, 2.0, 0.3]) == pytest.approx(ref.pvalue)


def test_borderline_is_near_alpha_or_where_the_tests_disagree():
    assert stats.is_borderline(0.051, 0.2)
    assert stats.is_borderline(0.03, 0.051)  # e.g. permutation 0.03, Welch 0.051
    assert not stats.is_borderline(0.01, 0.02) and not stats.is_borderline(0.3, 0.4)
    assert not stats.is_borderline(float("nan"), 0.01)


def test_a_rate_interval_is_truncated_to_the_rates_range():
    values = [0.0, 0.0, 0.0, 0.0, 0.6]  # mean 0.12, t half-width about 0.33
    low, high = stats.t_interval(values)
    assert low < 0 < high < 1
    assert stats.t_interval(values, bounds=stats.RATE_BOUNDS) == (0.0, high)
    assert stats.t_interval([1.0, 1.0, 0.4, 1.0, 1.0], bounds=stats.RATE_BOUNDS)[1] == 1.0
