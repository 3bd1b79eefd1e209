"""Table IV (success rate and time to goal after 500/1000/3000 episodes) with seed-level CIs,
its markdown rendering next to the paper's numbers, and the pairwise tests at the last checkpoint.
"""

from __future__ import annotations

import io
import math
from itertools import combinations

import numpy as np
import pandas as pd

from repro.report import stats
from repro.report.data import Dataset
from repro.schema import (
    ABLATION_METHODS,
    PAPER_METHODS,
    method_label,
    method_sort_key,
    summarize_evaluation,
)

# Paper, Table IV: {method: {episodes: (success fraction, average time to goal in s)}}.
PAPER_TABLE_IV = {
    "dqn": {500: (0.26, 15.7), 1000: (0.32, 13.9), 3000: (0.46, 12.8)},
    "dqn_gru": {500: (0.30, 15.2), 1000: (0.49, 12.6), 3000: (0.57, 10.8)},
    "dqn_gru_skip": {500: (0.48, 13.5), 1000: (0.65, 11.2), 3000: (0.87, 7.3)},
}

# Per-seed evaluation results summarised over seeds (``seed_summary``).
SEED_SUMMARY_COLUMNS = [
    "seeds",
    "success_rate",
    "success_rate_ci_low",
    "success_rate_ci_high",
    "time_to_goal_s",
    "time_to_goal_ci_low",
    "time_to_goal_ci_high",
]
TABLE_IV_COLUMNS = [
    "method",
    "episodes",
    *SEED_SUMMARY_COLUMNS,
    "paper_success_rate",
    "paper_time_to_goal_s",
]

CSV_FLOAT_FORMAT = "%.6f"


def per_seed_eval(ds: Dataset) -> pd.DataFrame:
    """One row per (method, checkpoint, seed) with an eval file: cases, successes,
    success_rate = successes / cases, time_to_goal_s = mean time over successful cases
    (NaN when none succeeded)."""
    rows = []
    for (method, seed), run in ds.runs.items():
        for ckpt, ev in run.evals.items():
            rows.append(
                {"method": method, "episodes": int(ckpt), "seed": int(seed)}
                | summarize_evaluation(ev)
            )
    cols = ["method", "episodes", "seed", "cases", "successes", "success_rate", "time_to_goal_s"]
    frame = pd.DataFrame(rows, columns=cols)
    if frame.empty:
        return frame
    order = frame["method"].map(method_sort_key)
    return (
        frame.assign(_o=order)
        .sort_values(["_o", "episodes", "seed"], kind="stable")
        .drop(columns="_o")
        .reset_index(drop=True)
    )


def seed_summary(per_seed: pd.DataFrame) -> dict:
    """``SEED_SUMMARY_COLUMNS`` of some per-seed rows: means over seeds and 95% t-intervals
    over seeds (``stats.t_interval``; its coverage at this many seeds is measured by
    ``stats.interval_coverage``); seeds without a success have no time to goal."""
    sr = per_seed["success_rate"].to_numpy(dtype=float)
    tt = per_seed["time_to_goal_s"].to_numpy(dtype=float)
    tt = tt[np.isfinite(tt)]
    values = [
        len(per_seed),
        float(sr.mean()) if sr.size else math.nan,
        *stats.t_interval(sr, bounds=stats.RATE_BOUNDS),
        float(tt.mean()) if tt.size else math.nan,
        *stats.t_interval(tt),
    ]
    return dict(zip(SEED_SUMMARY_COLUMNS, values, strict=True))


def table_iv(ds: Dataset, per_seed: pd.DataFrame | None = None) -> pd.DataFrame:
    """Table IV rows (method x checkpoint, columns ``TABLE_IV_COLUMNS``): means over seeds and
    95% t-intervals over seeds (``seed_summary``)."""
    if per_seed is None:
        per_seed = per_seed_eval(ds)
    rows = []
    for method in ds.methods:
        for ckpt in ds.checkpoints:
            sel = per_seed[(per_seed["method"] == method) & (per_seed["episodes"] == ckpt)]
            paper = PAPER_TABLE_IV.get(method, {}).get(ckpt, (math.nan, math.nan))
            rows.append(
                {
                    "method": method,
                    "episodes": int(ckpt),
                    **seed_summary(sel),
                    "paper_success_rate": paper[0],
                    "paper_time_to_goal_s": paper[1],
                }
            )
    frame = pd.DataFrame(rows, columns=TABLE_IV_COLUMNS)
    return frame.astype({"episodes": int, "seeds": int})


NO_SKIP_SUFFIX = ", evaluated without skipping"  # claims.without_skipping_key's


def row_label(method: str) -> str:
    """A Table IV row's method: its label, marked when evaluated without skipping."""
    if method.endswith(NO_SKIP_SUFFIX):
        return method_label(method.removesuffix(NO_SKIP_SUFFIX)) + NO_SKIP_SUFFIX
    return method_label(method)


def without_skipping_table(per_seed: pd.DataFrame) -> pd.DataFrame:
    """Table IV rows (``TABLE_IV_COLUMNS``, no paper values) of the runs evaluated without
    skipping (``conditions.without_skipping_per_seed``), per method and checkpoint."""
    rows = []
    for method in sorted(set(per_seed["method"]), key=lambda m: method_sort_key(
            m.removesuffix(NO_SKIP_SUFFIX))):  # fmt: skip
        for ckpt in sorted(set(per_seed.loc[per_seed["method"] == method, "episodes"])):
            sel = per_seed[(per_seed["method"] == method) & (per_seed["episodes"] == ckpt)]
            rows.append(
                {
                    "method": method,
                    "episodes": int(ckpt),
                    **seed_summary(sel),
                    "paper_success_rate": math.nan,
                    "paper_time_to_goal_s": math.nan,
                }
            )
    return pd.DataFrame(rows, columns=TABLE_IV_COLUMNS)


def csv_text(frame: pd.DataFrame) -> str:
    """CSV text with a fixed float format and empty cells for NaN (byte-stable)."""
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format=CSV_FLOAT_FORMAT, na_rep="", lineterminator="\n")
    return buf.getvalue()


def table_iv_csv(frame: pd.DataFrame) -> str:
    return csv_text(frame[TABLE_IV_COLUMNS])


def pairwise_tests(per_seed: pd.DataFrame, checkpoint: int) -> pd.DataFrame:
    """Welch and exact permutation tests of per-seed success rates at ``checkpoint`` for the
    paper's three pairs (a vs b, sign: b - a), each Holm-adjusted over the three (the family
    of claim C1 at that checkpoint); Cohen's d above ``stats.d_floor``, probability of improvement
    P(b > a) and the smallest d detectable with 80% power at the pair's seed count."""
    at = per_seed[per_seed["episodes"] == checkpoint] if len(per_seed) else per_seed
    rows = []
    for a, b in combinations(PAPER_METHODS, 2):
        xa = at.loc[at["method"] == a, "success_rate"].to_numpy(dtype=float)
        xb = at.loc[at["method"] == b, "success_rate"].to_numpy(dtype=float)
        n = min(xa.size, xb.size)
        rows.append(
            {
                "a": a,
                "b": b,
                "n_a": xa.size,
                "n_b": xb.size,
                "mean_a": float(xa.mean()) if xa.size else math.nan,
                "mean_b": float(xb.mean()) if xb.size else math.nan,
                **stats.two_sample(xb, xa, "success_rate"),
                "prob_improvement": stats.probability_of_improvement(xa, xb),
                "detectable_d": stats.detectable_effect_size(n),
            }
        )
    frame = pd.DataFrame(rows)
    frame["p_holm"] = stats.holm(frame["p"].to_numpy())
    frame["p_permutation_holm"] = stats.holm(frame["p_permutation"].to_numpy())
    return frame


def coverage_sentence(n: int) -> str:
    """What the intervals' coverage at ``n`` seeds is, measured by simulation."""
    if n < 2:
        return ""
    c = stats.interval_coverage(n)
    return (
        f"Measured coverage of the nominal 95% at {n} seeds ({stats.COVERAGE_TRIALS} "
        "simulated samples, `stats.interval_coverage`): t-interval "
        f"{100 * c['t_normal']:.1f}% on normal data, {100 * c['t_skewed']:.1f}% on data "
        f"skewed toward a ceiling; the percentile bootstrap used before: "
        f"{100 * c['bootstrap_normal']:.1f}% and {100 * c['bootstrap_skewed']:.1f}%."
    )


def fmt_value(x: float, fmt: str, unit: str = "", missing: str = "–") -> str:
    """The report's one number formatter: ``x`` in ``fmt`` with ``unit``, or ``missing``
    where it is None or not finite (NaN: no value, e.g. no successful case)."""
    return missing if x is None or not np.isfinite(x) else format(x, fmt) + unit


def fmt_pct(x: float) -> str:
    return fmt_value(100 * x, ".1f", unit="%")


def fmt_ci(lo: float, hi: float, fmt: str) -> str:
    """`` [lo, hi]``; a cell where every seed has one value (lo == hi: at the ceiling, or
    the floor) has no interval and says so instead of a zero-width one."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return ""
    return " (every seed)" if lo == hi else f" [{lo:{fmt}}, {hi:{fmt}}]"


def _table_iv_rows(
    table: pd.DataFrame, per_seed: pd.DataFrame, n_expected: int, per_method: dict | None = None
) -> list[str]:
    """Table IV's rows; a method with fewer seeds than expected (``per_method``'s count,
    grid.json's seeds of that method, else ``n_expected``) is marked incomplete."""
    out = []
    for r in table.itertuples(index=False):
        notes = []
        expected = len((per_method or {}).get(r.method, ())) or n_expected
        if r.seeds < expected:
            notes.append(f"incomplete ({r.seeds}/{expected} seeds)")
        at = per_seed[(per_seed["method"] == r.method) & (per_seed["episodes"] == r.episodes)]
        timed = int(np.isfinite(at["time_to_goal_s"].to_numpy(dtype=float)).sum())
        if timed == 0 and r.seeds:
            notes.append("no success: no time to goal")
        elif timed < r.seeds:
            notes.append(f"time to goal over {timed} of {r.seeds} seeds (others: no success)")
        note = "; ".join(notes)
        sr = fmt_pct(r.success_rate) + fmt_ci(
            100 * r.success_rate_ci_low, 100 * r.success_rate_ci_high, ".1f"
        )
        tt = fmt_value(r.time_to_goal_s, ".2f") + fmt_ci(
            r.time_to_goal_ci_low, r.time_to_goal_ci_high, ".2f"
        )
        psr = fmt_value(100 * r.paper_success_rate, ".0f", unit="%")
        out.append(
            f"| {row_label(r.method)} | {r.episodes} | {r.seeds} | {sr} | {psr} | {tt} "
            f"| {fmt_value(r.paper_time_to_goal_s, '.1f')} | {note} |"
        )
    return out


def table_iv_markdown(
    ds: Dataset,
    table: pd.DataFrame,
    per_seed: pd.DataFrame,
    warnings: list[str],
    references: pd.DataFrame | None = None,
    without_skipping: pd.DataFrame | None = None,
    without_skipping_seeds: pd.DataFrame | None = None,
) -> str:
    """Table IV next to the paper; ``references`` (``conditions.reference_rows``) adds the
    reference rules as marked rows that are not learned; ``without_skipping``
    (``without_skipping_table``, of the per-seed rows ``without_skipping_seeds``) the
    skipping runs evaluated with skip 1 as marked rows."""

    n_expected = len(ds.seeds)
    out = [
        "# Table IV: success rate and time to goal, ours vs the paper",
        "",
        f"Data: `{ds.data_dir}`. Expected seeds per method: {n_expected}"
        + (f" ({', '.join(map(str, ds.seeds))})." if ds.seeds else "."),
        "",
        "Ours: mean over seeds of the per-seed evaluation result (success rate = successful "
        "cases / cases; time to goal = mean over that seed's successful cases; seeds without "
        "a success are left out of the time column). Brackets: 95% t-interval over seeds "
        '(mean +- t_{n-1} SD / sqrt(n)); none with fewer than 2 seeds; "(every seed)" where '
        "every seed has the same value (at the ceiling or the floor: no interval to give). "
        + coverage_sentence(n_expected)
        + " Paper: Table IV of Kim, Nengroo, Har (single numbers, no seeds or intervals "
        "reported).",
        "",
    ]
    if obstacle_stages := sorted(ds.stages - {1}):
        out += [
            "The paper's numbers are from its testbed, walls only (stage 1). These runs trained "
            f"on stage {', '.join(map(str, obstacle_stages))}, with obstacles: "
            "another task, so the paper's columns are context here, not a target.",
            "",
        ]
    out += [
        "| method | episodes | seeds | success rate (ours) | success rate (paper) "
        "| time to goal, s (ours) | time to goal, s (paper) | note |",
        "|---|---:|---:|---|---:|---|---:|---|",
    ]
    header = out[-2:]
    ablation = table["method"].isin(ABLATION_METHODS)
    out += _table_iv_rows(table[~ablation], per_seed, n_expected, ds.method_seeds)
    if ablation.any():
        out += [
            "",
            "Ablations, not in the paper (`make ablations`): each changes one thing of a "
            "paper method (`repro/schema.py`, `ABLATION_PARENTS`).",
            "",
            *header,
        ]
        out += _table_iv_rows(table[ablation], per_seed, n_expected, ds.method_seeds)

    if without_skipping is not None and len(without_skipping):
        out += [
            "",
            "Evaluated without skipping, not the paper's protocol as we read it (the conditions "
            "sweep's `without_skipping` family, `repro conditions --only without_skipping`): "
            "the same runs of the skipping methods at each checkpoint, on the same cases and "
            "task, acting greedily at every step (skip 1) instead of holding each decision "
            "for their training skip. Algorithm 1 of the paper puts the skip rule in training; "
            "the paper does not say how it evaluated.",
            "",
            *header,
        ]
        out += _table_iv_rows(without_skipping, without_skipping_seeds, n_expected)

    if references is not None and len(references):
        out += [
            "",
            "Reference rows, not learned: the memoryless heading rule "
            "`a = clip(2 - round(phi / (pi/8)), 0, 4)`, and the clearance rule (the heading rule "
            "plus a LiDAR check that turns away from an obstacle in its path), on the same cases "
            f"and task (`{references['condition'].iloc[0]}` of the conditions sweep, `make "
            "conditions`). A method can only show that it learned more than heading to the goal "
            "where it beats the heading rule, and more than a simple obstacle check where it "
            "beats the clearance rule.",
            "",
            "| reference | success rate | time to goal, s | collisions | time-outs |",
            "|---|---:|---:|---:|---:|",
        ]
        for r in references.itertuples(index=False):
            out.append(
                f"| {method_label(r.method)} | {fmt_pct(r.success_rate)} "
                f"| {fmt_value(r.time_to_goal_s, '.2f')} | {fmt_pct(r.collision_rate)} "
                f"| {fmt_pct(r.timeout_rate)} |"
            )

    last = max(ds.checkpoints) if ds.checkpoints else None
    out += ["", f"## Pairwise comparisons of success rate after {last} episodes", ""]
    if last is not None:
        pw = pairwise_tests(per_seed, last)
        out += [
            "Welch t-test (scipy.stats.ttest_ind, equal_var=False) and the exact permutation "
            "test (every split of the seeds) of the per-seed success rates, B vs A (positive t "
            "and d: B higher); p-values Holm-corrected over the three pairs, the same family "
            "as claim C1 at this checkpoint in `claims.md` (the same p values). Primary test: "
            f"the {stats.PRIMARY_TEST} test. Cohen's d uses the pooled SD over seeds, shown "
            f"only where that is at least {stats.D_FLOOR['success_rate']:g} (two cases of 100). "
            "P(B > A): probability that a random seed of B beats a random seed of A (ties count "
            "half). Detectable d: the smallest effect a two-sided t-test with this many seeds "
            "per group detects with 80% power at alpha = 0.05 (noncentral t).",
            "",
            "| A | B | seeds (A/B) | success A | success B | B − A | Welch t | p Welch "
            "| Holm p Welch | p permutation | Holm p permutation | Cohen's d | P(B > A) "
            "| detectable d |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in pw.itertuples(index=False):
            d = fmt_value(r.cohens_d, ".2f") if np.isfinite(r.cohens_d) else f"– ({r.d_note})"
            out.append(
                f"| {r.a} | {r.b} | {r.n_a}/{r.n_b} | {fmt_pct(r.mean_a)} | {fmt_pct(r.mean_b)} "
                f"| {fmt_value(100 * (r.mean_b - r.mean_a), '+.1f', unit=' pp')} "
                f"| {fmt_value(r.t, '.2f')} | {fmt_value(r.p, '.3g')} "
                f"| {fmt_value(r.p_holm, '.3g')} | {fmt_value(r.p_permutation, '.3g')} "
                f"| {fmt_value(r.p_permutation_holm, '.3g')} | {d} "
                f"| {fmt_value(r.prob_improvement, '.2f')} | {fmt_value(r.detectable_d, '.2f')} |"
            )
        n = int(pw[["n_a", "n_b"]].min(axis=1).min()) if len(pw) else 0
        refs = (
            f"for reference, d = 2 needs {stats.required_seeds(2.0)} seeds per group, "
            f"d = 1.5 needs {stats.required_seeds(1.5)}, d = 1 needs {stats.required_seeds(1.0)}"
        )
        out.append("")
        if n >= 2:
            out.append(
                f"With {n} seeds per group only large effects are detectable: 80% power at "
                f"alpha = 0.05 needs Cohen's d >= {stats.detectable_effect_size(n):.2f} ({refs}). "
                "A non-significant difference here is therefore weak evidence of no difference."
            )
        else:
            out.append(f"Fewer than 2 seeds in some group: no test is possible ({refs}).")

    out += ["", "## Per-seed success rates", ""]
    seeds = sorted(per_seed["seed"].unique()) if len(per_seed) else []
    out.append("| method | episodes | " + " | ".join(f"seed {s}" for s in seeds) + " |")
    out.append("|---|---:|" + "---:|" * len(seeds))
    for method in ds.methods:
        for ckpt in ds.checkpoints:
            sel = per_seed[(per_seed["method"] == method) & (per_seed["episodes"] == ckpt)]
            by_seed = dict(zip(sel["seed"], sel["success_rate"], strict=True))
            cells = [fmt_value(100 * by_seed.get(s, np.nan), ".0f", unit="%") for s in seeds]
            out.append(f"| {method} | {ckpt} | " + " | ".join(cells) + " |")

    if warnings:
        out += ["", "## Warnings", ""] + [f"- {w}" for w in warnings]
    return "\n".join(out) + "\n"
