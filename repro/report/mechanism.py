"""Does the skip advantage grow with the compute latency C? (``paper_tables/skip_latency.md``)

The mechanism the paper's loop suggests (reference facts, section 7): under latency each
action comes from a stale scan while the previous command still runs; holding an action for
10 steps makes that running command predictable. If that is why skipping helps, the success
of a skipping policy relative to its non-skipping twin should rise with C.

The conditions sweep evaluates every stage-1 run at C = 0, 0.05, 0.1, 0.2, 0.3, 0.4 s (no
jitter; conditions ``ros_gazebo_C<c>``). Per training run, the slope of success over C is an
ordinary least-squares fit over those six points; a pair's slopes (skip vs no skip, separate
seeds) are compared with the report's primary test (``stats.PRIMARY_TEST``: the exact
permutation test over seeds) with Welch's t-test beside it, each Holm-corrected over the pairs
of the table; the verdict follows the primary test ("borderline" as in the claims:
``stats.is_borderline``). The heading rule is one deterministic policy: its slopes are shown,
not tested.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd

from repro import layout
from repro.report import stats
from repro.report.conditions import split_key
from repro.report.tables import csv_text

# (with skipping, without: they differ only in the skip)
SKIP_PAIRS = [("dqn_gru_skip", "dqn_gru"), ("dqn_skip", "dqn")]
RULE_PAIR = ("heading_rule_skip10", "heading_rule")
_LATENCY = re.compile(r"^ros_gazebo_C(\d+(?:\.\d+)?)$")
COLUMNS = [
    "trained_in",
    "with_skip",
    "without_skip",
    "latency_s",
    "success_with_skip",
    "success_without_skip",
    "difference",
]
SLOPE_COLUMNS = [
    "trained_in",
    "with_skip",
    "without_skip",
    "slope_with_skip",
    "slope_without_skip",
    "seeds",
    "t",
    "p",
    "p_holm",
    "p_permutation",
    "p_permutation_holm",
    "verdict",
]


def latency_seeds(seeds: pd.DataFrame) -> pd.DataFrame:
    """The latency conditions' per-seed rows, with ``latency_s`` and the run's training
    source (``trained_in``: ideal, or the regime directory) and bare method name."""
    rows = seeds[seeds["condition"].str.match(_LATENCY.pattern)].copy()
    if rows.empty:  # a sweep without the latency conditions (e.g. the smoke's)
        return rows.assign(latency_s=[], trained_in=[], bare=[])
    rows["latency_s"] = rows["condition"].str.extract(_LATENCY.pattern)[0].astype(float)
    keys = rows["method"].map(split_key)
    rows["trained_in"] = [
        s if s not in (layout.MAIN_SOURCE, layout.BASELINES) else layout.regime_name()
        for s, _ in keys
    ]
    rows["bare"] = [bare for _, bare in keys]
    return rows


def _slopes(rows: pd.DataFrame, method: str) -> np.ndarray:
    """One OLS slope of success over C per seed (runs evaluated at fewer than 2 Cs dropped)."""
    out = []
    for _, g in rows[rows["bare"] == method].groupby("seed"):
        if g["latency_s"].nunique() >= 2:
            out.append(np.polyfit(g["latency_s"], g["success_rate"], 1)[0])
    return np.asarray(out, dtype=float)


def skip_latency_tables(seeds: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """(per-C means and differences, per-pair slopes and tests) for every training source
    that has both methods of a pair; the rule (trained in nothing) appears once."""
    rows = latency_seeds(seeds)
    means, slopes = [], []
    groups = [("not learned", RULE_PAIR, rows[rows["bare"].isin(RULE_PAIR)])]
    for src in sorted(set(rows["trained_in"]), key=_source_order):
        trained = rows[rows["trained_in"] == src]
        groups += [(src, pair, trained[trained["bare"].isin(pair)]) for pair in SKIP_PAIRS]
    for trained, (a, b), sel in groups:
        rule = (a, b) == RULE_PAIR
        if not (sel["bare"] == a).any() or not (sel["bare"] == b).any():
            continue
        for c, g in sel.groupby("latency_s"):
            sa = g.loc[g["bare"] == a, "success_rate"].mean()
            sb = g.loc[g["bare"] == b, "success_rate"].mean()
            means.append([trained, a, b, float(c), sa, sb, sa - sb])
        ka, kb = _slopes(sel, a), _slopes(sel, b)
        t, p = (math.nan, math.nan) if rule else stats.welch(ka, kb)
        p_perm = math.nan if rule else stats.permutation_test(ka, kb)
        slopes.append(
            dict(trained_in=trained, with_skip=a, without_skip=b,
                 slope_with_skip=float(ka.mean()) if ka.size else math.nan,
                 slope_without_skip=float(kb.mean()) if kb.size else math.nan,
                 seeds=f"{ka.size}/{kb.size}", t=t, p=p, p_permutation=p_perm)
        )  # fmt: skip
    welch_holm = stats.holm([r["p"] for r in slopes])
    perm_holm = stats.holm([r["p_permutation"] for r in slopes])
    for r, ph, pp in zip(slopes, welch_holm, perm_holm, strict=True):
        r["p_holm"], r["p_permutation_holm"] = float(ph), float(pp)
        primary, other = stats.primary_and_other(ph, pp)
        diff = r["slope_with_skip"] - r["slope_without_skip"]
        if math.isfinite(primary):
            grows = "**grows with C**" if diff > 0 else "**shrinks with C**"
            if stats.is_borderline(primary, other):
                r["verdict"] = f"borderline, {grows.strip('*')}"
            else:
                r["verdict"] = grows if primary < stats.ALPHA else "n.s."
        else:
            r["verdict"] = "not tested (one policy)" if r["trained_in"] == "not learned" else "-"
    return pd.DataFrame(means, columns=COLUMNS), pd.DataFrame(slopes, columns=SLOPE_COLUMNS)


def _source_order(src: str) -> tuple:
    return (src != "ideal", src != "ros_gazebo", src)


def skip_latency_csv(means: pd.DataFrame) -> str:
    return csv_text(means)


def _slope(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{round(x, 2) + 0.0:+.2f}"  # no "-0.00"


def _pp(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{int(round(100 * x)):+d}"  # no "-0"


def skip_latency_markdown(means: pd.DataFrame, slopes: pd.DataFrame) -> str:
    cs = sorted(means["latency_s"].unique()) if len(means) else []
    lines = [
        "# Does the skip advantage grow with the compute latency C?",
        "",
        "Success with skipping minus success without (percentage points, mean over seeds), "
        "on stage 1 of the paper's loop at each C (no jitter), from the conditions sweep "
        "(`make conditions`). Each run is evaluated at its last checkpoint. Slope: the "
        "ordinary least-squares slope of a run's success over C (per second, mean over seeds). "
        f"The exact {stats.PRIMARY_TEST} test over seeds compares the two methods' slopes "
        "(the primary test; Welch's t-test beside it), each Holm-corrected over the rows; "
        "borderline: a primary Holm p in [0.05, 0.10) or the two tests on either side of 0.05. "
        "Generated by `make figures` (`repro/report/mechanism.py`).",
        "",
        "| trained in | with skip - without | "
        + " | ".join(f"C = {c:g} s" for c in cs)
        + " | slope with skip | slope without | seeds | p (Holm) "
        f"| {stats.OTHER_TEST_NAME} p (Holm) "
        "| the skip advantage |",
        "|---|---|" + "---:|" * len(cs) + "---:|---:|---|---:|---:|---|",
    ]
    for s in slopes.itertuples():
        sel = means[(means["trained_in"] == s.trained_in) & (means["with_skip"] == s.with_skip)]
        by_c = dict(zip(sel["latency_s"], sel["difference"], strict=True))
        primary, other = stats.primary_and_other(s.p_holm, s.p_permutation_holm)
        p, p_other = ("-" if not math.isfinite(x) else f"{x:.2g}" for x in (primary, other))
        lines.append(
            f"| {s.trained_in} | `{s.with_skip}` - `{s.without_skip}` | "
            + " | ".join(_pp(by_c.get(c, math.nan)) for c in cs)
            + f" | {_slope(s.slope_with_skip)} | {_slope(s.slope_without_skip)} | {s.seeds} | {p} "
            f"| {p_other} | {s.verdict} |"
        )
    lines += [
        "",
        "Per-C success of each method: `skip_latency.csv`. Runs trained on an obstacle stage "
        "are evaluated on stage 1 here too, outside their training task.",
        "",
    ]
    return "\n".join(lines)
