"""Seed-level statistics for the report: intervals, tests, Holm, effect sizes, power.

Every function takes per-seed values (one number per training seed): the seed, not the
evaluation episode, is the unit of replication, so intervals and tests are over seeds.

Declared before the stage-2 confirmatory grid has any run, for every verdict from then on:
the primary test is the exact permutation test of the difference in means over seeds
(``permutation_test``; all 252 splits of 5 vs 5 seeds, all 184,756 of 10 vs 10), two-sided;
Welch's t-test is shown beside it. The interval of a mean over seeds is the t-interval
(``t_interval``), whose coverage at n = 5 ``coverage`` measures by simulation.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy import optimize, stats

PRIMARY_TEST = "permutation"
OTHER_TEST_NAME = "Welch" if PRIMARY_TEST == "permutation" else "permutation"
"""How the tables name the test beside the primary one."""


def primary_and_other(p_welch: float, p_permutation: float) -> tuple[float, float]:
    """(the primary test's p, the other test's p), by ``PRIMARY_TEST``; each table stores
    both (``p_holm`` is Welch's, ``p_permutation_holm`` the permutation test's)."""
    if PRIMARY_TEST == "permutation":
        return p_permutation, p_welch
    return p_welch, p_permutation


__all__ = [
    "PRIMARY_TEST",
    "OTHER_TEST_NAME",
    "primary_and_other",
    "bootstrap_ci",
    "coverage",
    "permutation_test",
    "t_interval",
    "RATE_BOUNDS",
    "cohens_d",
    "detectable_effect_size",
    "holm",
    "one_sample",
    "power_two_sample",
    "probability_of_improvement",
    "required_seeds",
    "welch",
]


def _clean(values) -> np.ndarray:
    a = np.asarray(values, dtype=float).ravel()
    return a[np.isfinite(a)]


def bootstrap_ci(
    values: Sequence[float],
    confidence: float = 0.95,
    seed: int = 0,
    n_resamples: int = 9999,
    method: str = "percentile",
) -> tuple[float, float]:
    """Bootstrap confidence interval of the mean of ``values`` (NaNs dropped).

    Computed by ``scipy.stats.bootstrap`` with ``rng=np.random.default_rng(seed)``, so the
    result is deterministic. Percentile is the default because BCa's acceleration estimate
    is unstable with the 3-10 seeds typical here. Degenerate cases: fewer than 2 values ->
    (nan, nan); all values identical -> (value, value) (scipy would return nan there).
    """
    a = _clean(values)
    if a.size < 2:
        return (math.nan, math.nan)
    if np.all(a == a[0]):
        return (float(a[0]), float(a[0]))
    res = stats.bootstrap(
        (a,),
        np.mean,
        confidence_level=confidence,
        n_resamples=n_resamples,
        method=method,
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Welch's two-sided t-test (``scipy.stats.ttest_ind(equal_var=False)``): (t, p).

    t > 0 when mean(a) > mean(b). Returns (nan, nan) when either group has fewer than 2
    values, and scipy's nan when both groups have zero variance.
    """
    x, y = _clean(a), _clean(b)
    if x.size < 2 or y.size < 2:
        return (math.nan, math.nan)
    if np.ptp(x) == 0 and np.ptp(y) == 0:
        # Undefined (no variance): scipy's nan, without its "catastrophic cancellation"
        # warning; the report says "no difference (every seed equal)" or "no variance".
        return (math.nan, math.nan)
    with warnings.catch_warnings():  # one constant group: the moment warning is spurious
        warnings.filterwarnings("ignore", "Precision loss", RuntimeWarning)
        res = stats.ttest_ind(x, y, equal_var=False)
    return (float(res.statistic), float(res.pvalue))


def one_sample(a: Sequence[float], value: float) -> tuple[float, float]:
    """Two-sided one-sample t-test of mean(a) against a fixed ``value``
    (``scipy.stats.ttest_1samp``): (t, p), t > 0 when mean(a) > value. (nan, nan) with
    fewer than 2 values or none varying (the report then states the fact instead)."""
    x = _clean(a)
    if x.size < 2 or np.ptp(x) == 0 or not math.isfinite(value):
        return (math.nan, math.nan)
    res = stats.ttest_1samp(x, value)
    return (float(res.statistic), float(res.pvalue))


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values, in the input order.

    Sort ascending, multiply the i-th smallest (0-based) by (m - i), take the running
    maximum so adjusted values keep the order of the raw ones, and cap at 1. NaN entries
    stay NaN and do not count towards m.
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(np.isfinite(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.maximum.accumulate((m - np.arange(m)) * p[order])
    out[order] = np.minimum(adj, 1.0)
    return out


def cohens_d(a: Sequence[float], b: Sequence[float]) -> float:
    """Cohen's d = (mean(a) - mean(b)) / pooled SD (ddof=1); nan if undefined.

    With zero pooled SD: nan when the means are equal, else +-inf.
    """
    x, y = _clean(a), _clean(b)
    if x.size < 2 or y.size < 2:
        return math.nan
    pooled = ((x.size - 1) * x.var(ddof=1) + (y.size - 1) * y.var(ddof=1)) / (x.size + y.size - 2)
    diff = float(x.mean() - y.mean())
    if pooled == 0:
        return math.nan if diff == 0 else math.copysign(math.inf, diff)
    return diff / math.sqrt(pooled)


def power_two_sample(d: float, n_per_group: int, alpha: float = 0.05) -> float:
    """Power of the two-sided two-sample t-test with ``n_per_group`` per group at effect ``d``.

    Noncentral t with df = 2n - 2 and noncentrality d * sqrt(n / 2). The lower tail is
    written as sf at -nc because nct.cdf returns nan for large nc.
    """
    df = 2 * n_per_group - 2
    tc = stats.t.ppf(1 - alpha / 2, df)
    nc = d * math.sqrt(n_per_group / 2)
    return float(stats.nct.sf(tc, df, nc) + stats.nct.sf(tc, df, -nc))


def detectable_effect_size(n_per_group: int, alpha: float = 0.05, power: float = 0.8) -> float:
    """Smallest Cohen's d that a two-sided t-test with ``n_per_group`` seeds per group
    detects with the given power (root of ``power_two_sample(d) = power``, by brentq).

    Equal-variance t power is used as the usual approximation to Welch's. Values:
    n=5 -> 2.02, n=6 -> 1.80, n=9 -> 1.41, n=17 -> 0.99; equivalently d=2 needs 6 seeds,
    1.5 needs 9 and 1 needs 17 (see ``required_seeds``). nan for n < 2.
    """
    if n_per_group < 2:
        return math.nan
    return float(
        optimize.brentq(
            lambda d: power_two_sample(d, n_per_group, alpha) - power, 1e-9, 100.0, xtol=1e-10
        )
    )


def required_seeds(d: float, alpha: float = 0.05, power: float = 0.8, n_max: int = 10000) -> int:
    """Smallest seeds per group at which the two-sided t-test reaches ``power`` at effect d."""
    for n in range(2, n_max + 1):
        if power_two_sample(d, n, alpha) >= power:
            return n
    raise ValueError(f"d={d} needs more than {n_max} seeds per group")


def probability_of_improvement(a: Sequence[float], b: Sequence[float]) -> float:
    """P(X_b > X_a) + 0.5 P(X_b = X_a) over all seed pairs (rliable's probability of
    improvement of b over a, i.e. the Mann-Whitney U statistic / (n_a n_b)); nan if empty."""
    x, y = _clean(a), _clean(b)
    if x.size == 0 or y.size == 0:
        return math.nan
    diff = y[:, None] - x[None, :]
    return float(((diff > 0).sum() + 0.5 * (diff == 0).sum()) / diff.size)


RATE_BOUNDS = (0.0, 1.0)


def t_interval(
    values: Sequence[float], confidence: float = 0.95, bounds: tuple[float, float] | None = None
) -> tuple[float, float]:
    """Student-t interval of the mean over seeds (NaNs dropped): mean +- t_{n-1} s / sqrt(n).
    (nan, nan) with fewer than 2 values; (v, v) when every value is v (a ceiling or floor
    cell, which the report marks as such). ``bounds`` (e.g. ``RATE_BOUNDS`` for a rate)
    truncates the interval to the values the mean can take; that cannot lower its coverage."""
    a = _clean(values)
    if a.size < 2:
        return (math.nan, math.nan)
    if np.ptp(a) == 0:
        return (float(a[0]), float(a[0]))
    half = stats.t.ppf(0.5 + confidence / 2, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size)
    low, high = float(a.mean() - half), float(a.mean() + half)
    if bounds is not None:
        low, high = max(low, bounds[0]), min(high, bounds[1])
    return (low, high)


EXACT_SPLITS_MAX = 200_000


def permutation_test(a: Sequence[float], b: Sequence[float], seed: int = 0) -> float:
    """Two-sided permutation test of mean(a) - mean(b) over seeds: the fraction of the
    splits of the pooled values into groups of len(a) and len(b) whose |difference of means|
    is at least the observed one (a tolerance of 1e-12 counts ties). Exact, over every split,
    up to ``EXACT_SPLITS_MAX`` splits (10 vs 10 seeds: 184,756); beyond, 100,000 random
    splits from ``seed`` plus the observed one. nan with fewer than 2 values in a group."""
    from itertools import combinations

    x, y = _clean(a), _clean(b)
    if x.size < 2 or y.size < 2:
        return math.nan
    pooled = np.concatenate([x, y])
    n, k = pooled.size, x.size
    observed = abs(x.mean() - y.mean())
    total = pooled.sum()
    if math.comb(n, k) <= EXACT_SPLITS_MAX:
        index = np.array(list(combinations(range(n), k)))
    else:
        rng = np.random.default_rng(seed)
        index = np.argsort(rng.random((100_000, n)), axis=1)[:, :k]
    sums = pooled[index].sum(axis=1)
    diffs = np.abs(sums / k - (total - sums) / (n - k))
    hits = int((diffs >= observed - 1e-12).sum())
    if math.comb(n, k) > EXACT_SPLITS_MAX:
        return (hits + 1) / (len(index) + 1)
    return hits / len(index)


def coverage(
    interval, sampler, true_mean: float, n: int, trials: int = 2000, seed: int = 0
) -> float:
    """The fraction of ``trials`` samples of ``n`` values (``sampler(rng, n)``) whose
    ``interval(values)`` contains ``true_mean``: an interval's real coverage at this n."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(trials):
        low, high = interval(sampler(rng, n))
        hits += low <= true_mean <= high
    return hits / trials


def pooled_sd(a: Sequence[float], b: Sequence[float]) -> float:
    """The pooled SD over seeds (ddof=1) of two groups, Cohen's d's denominator; nan if
    either group has fewer than 2 values."""
    x, y = _clean(a), _clean(b)
    if x.size < 2 or y.size < 2:
        return math.nan
    var = ((x.size - 1) * x.var(ddof=1) + (y.size - 1) * y.var(ddof=1)) / (x.size + y.size - 2)
    return math.sqrt(var)


# Cohen's d is shown only where the pooled SD over seeds is at least this (in the measure's
# units): below, a group has (almost) no spread and d is a ratio of rounding noise.
D_FLOOR = {
    "success_rate": 0.02,  # two cases of the 100
    "time_to_goal_s": 0.2,  # one control step
}
D_FLOOR_RELATIVE = 0.01  # any other measure: 1% of the larger |mean| of the two groups


def d_floor(measure: str, a: Sequence[float], b: Sequence[float]) -> float:
    """The pooled-SD floor below which ``cohens_d_shown`` gives no d for ``measure``."""
    if measure in D_FLOOR:
        return D_FLOOR[measure]
    x, y = _clean(a), _clean(b)
    means = [abs(v.mean()) for v in (x, y) if v.size]
    return D_FLOOR_RELATIVE * max(means) if means else math.nan


def cohens_d_shown(measure: str, a: Sequence[float], b: Sequence[float]) -> tuple[float, str]:
    """(Cohen's d, "") where the pooled SD reaches ``d_floor``, else (nan, why not)."""
    sd, floor = pooled_sd(a, b), d_floor(measure, a, b)
    if not math.isfinite(sd):
        return (math.nan, "fewer than 2 seeds")
    if not sd >= floor:
        return (math.nan, f"pooled SD {sd:.2g} < floor {floor:.2g}")
    return (cohens_d(a, b), "")


def sign_flip_test(differences: Sequence[float]) -> float:
    """Exact two-sided sign-flip (paired permutation) test of mean(differences) = 0: the
    fraction of the 2^n sign patterns whose |mean| is at least the observed one (ties within
    1e-12 count). nan with fewer than 2 values; n is the number of seed pairs (<= 20)."""
    from itertools import product

    d = _clean(differences)
    if d.size < 2:
        return math.nan
    if d.size > 20:
        raise ValueError(f"sign_flip_test enumerates 2^n patterns; n = {d.size} > 20")
    signs = np.array(list(product((1.0, -1.0), repeat=d.size)))
    means = np.abs(signs @ d) / d.size
    return float((means >= abs(d.mean()) - 1e-12).mean())


# Verdicts: the primary test (``PRIMARY_TEST``) decides; "borderline" where its Holm p is in
# [ALPHA, BORDERLINE_BELOW) or the other test falls on the other side of ALPHA.
ALPHA = 0.05
BORDERLINE_BELOW = 0.10


def is_borderline(p_primary: float, p_other: float) -> bool:
    """Near ``ALPHA``: the primary p in [ALPHA, BORDERLINE_BELOW), or the two tests disagree
    about ALPHA (one below, one not)."""
    if not math.isfinite(p_primary):
        return False
    if ALPHA <= p_primary < BORDERLINE_BELOW:
        return True
    return math.isfinite(p_other) and (p_primary < ALPHA) != (p_other < ALPHA)


def _normal_sampler(rng, n):
    return rng.normal(0.7, 0.05, n)


def _skewed_sampler(rng, n):
    # success rates piled up near the ceiling: 1 - Exponential(mean 0.05), mean 0.95
    return 1.0 - rng.exponential(0.05, n)


COVERAGE_TRIALS = 2000


@functools.cache
def interval_coverage(n: int) -> dict[str, float]:
    """The 95% intervals' measured coverage at ``n`` seeds (``coverage``, fixed seeds): the
    t-interval the tables show, and the percentile bootstrap they used before, on normal
    data (mean 0.7, SD 0.05) and on data skewed toward a ceiling (1 - Exp(0.05), mean 0.95).
    The bootstrap uses 999 resamples and a quarter of the trials (it is slow)."""
    boot = lambda v: bootstrap_ci(v, n_resamples=999)  # noqa: E731
    out = {}
    for name, sampler, mean in (
        ("normal", _normal_sampler, 0.7),
        ("skewed", _skewed_sampler, 0.95),
    ):
        out[f"t_{name}"] = coverage(t_interval, sampler, mean, n, COVERAGE_TRIALS)
        out[f"bootstrap_{name}"] = coverage(boot, sampler, mean, n, COVERAGE_TRIALS // 4)
    return out


def two_sample(x: np.ndarray, y: np.ndarray, measure: str = "") -> dict:
    """One comparison of per-seed samples ``x`` against ``y`` (sign x - y): Welch's t and
    p, the exact permutation p and Cohen's d where the pooled SD reaches ``d_floor`` of
    ``measure`` (else nan, and ``d_note`` says why)."""
    t, p = welch(x, y)
    d, note = cohens_d_shown(measure, x, y)
    return {"t": t, "p": p, "p_permutation": permutation_test(x, y), "cohens_d": d, "d_note": note}
