"""The short answer across training regimes (``paper_tables/short_answer.md``).

A regime is one grid: the default ``<data>/runs`` (the ideal task, stage 1) and each
``<data>/<regime>/runs`` (``ros_gazebo``: the paper's loop; ``ros_gazebo_stage<N>``: the
paper's loop with obstacles). For each, ``claims.claims_table`` already decides every claim;
this module puts the decisions side by side (the last checkpoint for C1/C2, everything for
C3/C4) and adds what the reference rules (``repro.schema.REFERENCE_RULES``: the memoryless
heading rule, which ignores the LiDAR, and the clearance rule, which adds a LiDAR check) get
in the regime's own task, with a test of each paper method's success against each.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from repro import layout
from repro.report import stats
from repro.report.conditions import pct
from repro.report.data import Dataset
from repro.report.figures import CLEARANCE_RULE_COLOR
from repro.report.tables import fmt_value
from repro.schema import PAPER_METHODS, REFERENCE_RULES, method_label

# The rules each method is tested against (skip 1: as the paper's methods decide at each step).
TESTED_RULES = tuple(name for name, (_, skip) in REFERENCE_RULES.items() if skip == 1)

VERDICT_WORDS = {
    "supported": "**holds**",
    "contradicted": "**contradicted**",
    "paper's direction, not significant": "n.s., paper's direction",
    "opposite direction, not significant": "n.s., opposite direction",
    "no difference (every seed equal)": "equal (every seed)",
    "borderline, paper's direction": "**borderline**, paper's direction",
    "borderline, opposite direction": "**borderline**, opposite direction",
}


@dataclass
class Regime:
    name: str  # "ideal" for the default grid, else the regime directory's name
    ds: Dataset
    per_seed: pd.DataFrame  # tables.per_seed_eval
    claims: pd.DataFrame  # claims.claims_table
    references: pd.DataFrame  # conditions.reference_rows of the regime's own condition
    # each reference rule's (skip 1) case rows in that condition, by name; absent: not swept
    rule_cases: dict[str, pd.DataFrame] = field(default_factory=dict)
    without_skipping_cases: dict | None = None  # conditions.without_skipping_cases


def _num(x: float) -> str:
    return fmt_value(x, ".3g", missing="-")


def _cell(r) -> str:
    verdict = VERDICT_WORDS.get(r.verdict, r.verdict)
    means = f"{_num(r.mean_better)} vs {_num(r.mean_worse)}"
    p_perm = getattr(r, "p_permutation_holm", math.nan)  # absent in hand-made tables
    p_primary, p_other = stats.primary_and_other(r.p_holm, p_perm)
    other_name = stats.OTHER_TEST_NAME
    d = f"d = {r.cohens_d:.2g}" if math.isfinite(r.cohens_d) else "d: -"
    if math.isfinite(p_primary):
        other = f", {other_name} {p_other:.2g}" if math.isfinite(p_other) else ""
        return f"{verdict}: {means}, {d}, p = {p_primary:.2g}{other}"
    if math.isfinite(p_other):  # a table with only the other test's p (hand-made, or older)
        return f"{verdict}: {means}, {d}, {other_name} p = {p_other:.2g}"
    return f"{verdict}: {means}"


def interim(ds: Dataset) -> str | None:
    """Why a grid's tests are withheld, or None: its grid.json expects runs that are not
    finished yet (its tests are declared for the whole grid, so a part decides nothing)."""
    if ds.expected_runs is None or ds.complete:
        return None
    return f"interim: {ds.finished_runs} of {ds.expected_runs} runs finished, tests withheld"


def _title(regime: Regime) -> str:
    why = interim(regime.ds)
    return layout.regime_title(regime.name) + (f" ({why})" if why else "")


def _claim_rows(regime: Regime) -> dict[tuple, str]:
    """(claim, measure, episodes, better, worse) -> cell, for the short answer's rows."""
    if interim(regime.ds):
        return {}
    claims = regime.claims
    last = max(regime.ds.checkpoints) if regime.ds.checkpoints else None
    keep = ~claims["claim"].isin(["C1", "C2"]) | (claims["episodes"] == last)
    out = {}
    for r in claims[keep].itertuples():
        episodes = "last" if r.claim in ("C1", "C2") else r.episodes
        endpoint = getattr(r, "endpoint", "primary")  # tables from before the column
        key = (r.claim, r.measure, episodes, r.better, r.worse, r.paper_direction, endpoint)
        out[key] = _cell(r)
    return out


def _rule(regime: Regime, name: str):
    """The reference rule ``name``'s row of the regime's own condition, or None (not swept)."""
    ref = regime.references
    sel = ref[ref["method"] == name] if len(ref) else ref
    return sel.iloc[0] if len(sel) else None


def rule_rows(regime: Regime, name: str = "heading_rule") -> pd.DataFrame:
    """Each paper method's per-seed success at the last checkpoint against the reference rule
    ``name`` in the regime's own task: one-sample t-test, Holm over the methods (each rule
    its own family)."""
    cols = ["method", "episodes", "seeds", "mean", "rule", "t", "p", "p_holm", "verdict", "range"]
    rule = _rule(regime, name)
    if rule is None or not regime.ds.checkpoints or regime.per_seed.empty or interim(regime.ds):
        return pd.DataFrame(columns=cols)
    value, last = float(rule.success_rate), max(regime.ds.checkpoints)
    at = regime.per_seed[regime.per_seed["episodes"] == last]
    rows = []
    for method in [m for m in PAPER_METHODS if m in set(at["method"])]:
        sr = at.loc[at["method"] == method, "success_rate"].to_numpy(dtype=float)
        t, p = stats.one_sample(sr, value)
        rows.append(dict(method=method, episodes=last, seeds=sr.size, mean=sr.mean(), rule=value,
                         t=t, p=p, range=float(np.ptp(sr)) if sr.size else 0.0))  # fmt: skip
    for r, ph in zip(rows, stats.holm([r["p"] for r in rows]), strict=True):
        r["p_holm"] = float(ph)
        if math.isfinite(ph):
            word = "above" if r["mean"] > value else "below"
            r["verdict"] = f"**{word} the rule**" if ph < 0.05 else "n.s."
        elif r["seeds"] >= 2 and r["mean"] == value:
            r["verdict"] = "equal (every seed)"
        elif r["seeds"] >= 2 and r["range"] == 0:  # no spread: a fact, not a test (and not in Holm)
            r["verdict"] = f"every seed {'above' if r['mean'] > value else 'below'} the rule"
        else:
            r["verdict"] = "not testable"
    return pd.DataFrame(rows, columns=cols)


def short_answer_markdown(regimes: list[Regime]) -> str:
    titles = [_title(r) for r in regimes]
    lines = [
        "# Short answer: each claim of the paper in each training regime",
        "",
        "One column per grid (`data/runs`, `data/<regime>/runs`). C1/C2 at each grid's last "
        "checkpoint (the others: `claims.md` of the regime); C3/C4 over training. A cell is "
        "the verdict, the two means (expected better vs expected worse), Cohen's d (a dash "
        "where the pooled SD is below its floor) and the Holm-corrected p of the primary test, "
        f"the exact {stats.PRIMARY_TEST} test over seeds, with Welch's beside it (`claims.md`, "
        "which names each p's Holm family); **holds** needs the paper's direction at primary "
        "Holm p < 0.05, **borderline** marks a primary Holm p in [0.05, 0.10) or tests on "
        "either side of 0.05. Rows marked exploratory are not a claim's primary endpoint. "
        "`dqn_gru_skip, evaluated without skipping`: the same runs acting greedily at every "
        "step (skip 1), Table IV's marked rows. The heading rule is the memoryless "
        "`a = clip(2 - round(phi / (pi/8)), 0, 4)` in the grid's own task (conditions sweep, "
        "`make conditions`). Generated by `make figures` (`repro/report/regimes.py`).",
        "",
        "| claim | measure | paper expects | " + " | ".join(titles) + " |",
        "|---|---|---|" + "---|" * len(regimes),
    ]
    cells = [_claim_rows(r) for r in regimes]
    keys = list(dict.fromkeys(k for c in cells for k in c))
    for key in keys:
        claim, measure, episodes, better, worse, direction, endpoint = key
        what = f"{measure}, last checkpoint" if claim in ("C1", "C2") else measure
        what += "" if endpoint == "primary" else " (exploratory)"
        what = what.replace("|", "\\|")  # a pipe would end the cell
        row = [claim, what, f"`{better}` {direction} `{worse}`"]
        lines.append("| " + " | ".join(row + [c.get(key, "") for c in cells]) + " |")
    from repro.agents.policy import clearance_constants

    clear = clearance_constants()
    lines += ["", "What the reference rules get, and whether a learned method beats them:", ""]
    lines += ["| | " + " | ".join(titles) + " |", "|---|" + "---|" * len(regimes)]
    for rule in REFERENCE_RULES:
        row = []
        for r in regimes:
            s = _rule(r, rule)
            if s is None:
                row.append("not run")
                continue
            time = "-" if not np.isfinite(s.time_to_goal_s) else f"{s.time_to_goal_s:.2f} s"
            row.append(f"{pct(s.success_rate)} success, {time} to goal")
        lines.append(f"| {method_label(rule)} | " + " | ".join(row) + " |")
    for rule in TESTED_RULES:
        tests = [rule_rows(r, rule) for r in regimes]
        for method in PAPER_METHODS:
            row = []
            for t in tests:
                sel = t[t["method"] == method]
                if sel.empty:
                    row.append("")
                    continue
                s = sel.iloc[0]
                p = f", p = {s.p_holm:.2g}" if math.isfinite(s.p_holm) else ""
                row.append(f"{s.verdict}: {pct(s['mean'])} vs {pct(s.rule)}{p}")
            what = f"`{method}` vs the {rule.replace('_', ' ')} (success)"
            lines.append(f"| {what} | " + " | ".join(row) + " |")
    lines += [
        "",
        "Against a rule: one-sample t-test of the per-seed success rates at the last "
        "checkpoint against the rule's (one deterministic policy), Holm over the three methods "
        "of a regime, each rule its own family. A rule is deterministic, so its number is "
        "exact on these 100 cases, not on new goals; hence the case-level view below. The "
        "clearance rule is the heading rule plus a LiDAR check: it turns toward the freer side "
        f"when a beam's hit point lies in a strip ahead ({clear['half_width']:.2f} m half "
        f"width, {clear['clearance']:.2f} m deep: the collision range, the hardest turn's "
        "radius and two control steps of travel; `repro.agents.policy.clearance_constants`), "
        "constants fixed from the robot before any run of the stage-2 grid, never tuned on "
        "evaluation cases.",
    ]
    for rule in TESTED_RULES:
        lines += [
            "",
            f"Case by case against the {rule.replace('_', ' ')} (skip 1), last checkpoint: of "
            "the cases the rule fails, the share each method solves; of the cases it solves, "
            "the share each method fails. Per seed, mean over seeds with a 95% t-interval over "
            "seeds (exploratory).",
            "",
            "| | " + " | ".join(titles) + " |",
            "|---|" + "---|" * len(regimes),
        ]
        views = [rule_case_rows(r, rule) for r in regimes]
        methods = list(dict.fromkeys(m for v in views for m in v["method"]))
        for method in methods:
            row = []
            for v in views:
                sel = v[v["method"] == method]
                row.append("" if sel.empty else _case_cell(sel.iloc[0]))
            lines.append(f"| `{method}` | " + " | ".join(row) + " |")
    lines.append("")
    return "\n".join(lines)


CASE_COLUMNS = [
    "method",
    "seeds",
    "rule_fails",
    "solved_of_failed",
    "solved_low",
    "solved_high",
    "rule_solves",
    "failed_of_solved",
    "failed_low",
    "failed_high",
]


def rule_case_rows(regime: Regime, name: str = "heading_rule") -> pd.DataFrame:
    """Per paper method (and ``dqn_gru_skip`` evaluated without skipping) at the last
    checkpoint: of the reference rule ``name``'s failed cases, the share each seed solves,
    and of its solved cases, the share each seed fails; means over seeds with t-intervals."""
    from repro.report.claims import case_results, without_skipping_key

    rule = regime.rule_cases.get(name)
    last = max(regime.ds.checkpoints) if regime.ds.checkpoints else None
    if rule is None or last is None or interim(regime.ds):
        return pd.DataFrame(columns=CASE_COLUMNS)
    solved = rule.set_index("case")["success"] == 1
    cases = case_results(regime.ds, regime.without_skipping_cases)
    rows = []
    for method in [*PAPER_METHODS, without_skipping_key("dqn_gru_skip")]:
        evals = [ev for (seed, c), ev in sorted(cases.get(method, {}).items()) if c == last]
        if not evals:
            continue
        of_failed, of_solved = [], []
        for ev in evals:
            ok = ev.set_index("case")["success"].reindex(solved.index) == 1
            if (~solved).any():
                of_failed.append(float(ok[~solved].mean()))
            if solved.any():
                of_solved.append(float((~ok[solved]).mean()))
        rows.append(
            {
                "method": method,
                "seeds": len(evals),
                "rule_fails": int((~solved).sum()),
                "solved_of_failed": float(np.mean(of_failed)) if of_failed else math.nan,
                **dict(
                    zip(
                        ("solved_low", "solved_high"),
                        stats.t_interval(of_failed, bounds=stats.RATE_BOUNDS),
                        strict=True,
                    )
                ),
                "rule_solves": int(solved.sum()),
                "failed_of_solved": float(np.mean(of_solved)) if of_solved else math.nan,
                **dict(
                    zip(
                        ("failed_low", "failed_high"),
                        stats.t_interval(of_solved, bounds=stats.RATE_BOUNDS),
                        strict=True,
                    )
                ),
            }
        )
    return pd.DataFrame(rows, columns=CASE_COLUMNS)


def _share(mean: float, low: float, high: float) -> str:
    if not math.isfinite(mean):
        return "-"
    if not (math.isfinite(low) and math.isfinite(high)):
        return pct(mean)
    return f"{pct(mean)} (every seed)" if low == high else f"{pct(mean)} [{pct(low)}, {pct(high)}]"


def _case_cell(r) -> str:
    failed = (
        f"solves {_share(r.solved_of_failed, r.solved_low, r.solved_high)} of the rule's "
        f"{r.rule_fails} failures"
        if r.rule_fails
        else "the rule fails no case"
    )
    solved = (
        f"fails {_share(r.failed_of_solved, r.failed_low, r.failed_high)} of its "
        f"{r.rule_solves} successes"
        if r.rule_solves
        else "the rule solves no case"
    )
    return f"{failed}; {solved}"


RULE_STYLES = {
    "heading_rule": {"color": "black"},
    "clearance_rule": {"color": CLEARANCE_RULE_COLOR},
}


def regimes_figure(regimes: list[Regime]):
    """Success rate and time to goal at each grid's last checkpoint, one group per regime:
    per method the mean over seeds (marker) and the seeds (dots); the reference rules of the
    regime's own task as short horizontal bars (black: the heading rule, brown: the clearance
    rule; solid: skip 1, dotted: skip 10)."""
    import matplotlib.pyplot as plt

    from repro.report.figures import method_color
    from repro.schema import method_sort_key

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), layout="constrained")
    methods = sorted(
        {m for r in regimes for m in r.per_seed["method"].unique()}, key=method_sort_key
    )
    width = 0.8 / max(1, len(methods))
    labelled: set = set()  # each method in the legend once
    for i, r in enumerate(regimes):
        last = max(r.ds.checkpoints) if r.ds.checkpoints else None
        at = r.per_seed[r.per_seed["episodes"] == last] if last is not None else r.per_seed
        for j, m in enumerate(methods):
            x = i + (j - (len(methods) - 1) / 2) * width
            sel = at[at["method"] == m]
            if sel.empty:
                continue
            for ax, col, scale in ((axes[0], "success_rate", 100), (axes[1], "time_to_goal_s", 1)):
                v = sel[col].to_numpy(dtype=float) * scale
                ax.scatter([x] * len(v), v, s=9, color=method_color(m), alpha=0.45, lw=0)
                if np.isfinite(v).any():
                    label = method_label(m) if ax is axes[0] and m not in labelled else None
                    if label:
                        labelled.add(m)
                    ax.scatter([x], [np.nanmean(v)], s=40, color=method_color(m),
                               edgecolor="white", lw=0.5, label=label)  # fmt: skip
        for rule, (policy, skip) in REFERENCE_RULES.items():
            s = _rule(r, rule)
            if s is None:
                continue
            style = RULE_STYLES[policy] | {"ls": "-" if skip == 1 else ":", "lw": 1}
            label = method_label(rule) if rule not in labelled else None
            labelled.add(rule)
            axes[0].hlines(100 * s.success_rate, i - 0.45, i + 0.45, label=label, **style)
            if np.isfinite(s.time_to_goal_s):
                axes[1].hlines(s.time_to_goal_s, i - 0.45, i + 0.45, **style)
    # One line per part of the title: four regimes side by side do not fit one line each.
    titles = [
        layout.regime_title(r.name).replace(", ", "\n", 1)
        + (f"\n{r.ds.finished_runs} of {r.ds.expected_runs} runs" if interim(r.ds) else "")
        for r in regimes
    ]
    for ax, ylabel in (
        (axes[0], "evaluation success rate (%)"),
        (axes[1], "time to goal over successful cases (s)"),
    ):
        ax.set_xticks(range(len(regimes)), titles, fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, axis="y")
    axes[0].set_ylim(-2, 102)
    handles, labels = axes[0].get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    fig.legend(unique.values(), unique.keys(), loc="outside lower center", ncol=4, fontsize=7)
    fig.suptitle(
        "Each regime at its grid's last checkpoint: seeds (dots), mean (marker), reference rules "
        "(bars: black the heading rule, brown the clearance rule)",
        fontsize=10,
    )
    return fig


def _result(success: float, time_s: float) -> str:
    """A headline cell: success rate, then time to goal (s) when there is one."""
    if not math.isfinite(success):
        return "–"
    return f"{pct(success)} · {time_s:.1f} s" if math.isfinite(time_s) else pct(success)


def headline_markdown(regimes: list[Regime]) -> str:
    """The README's results table: the paper's Table IV beside ours in every regime, each at
    the paper's last checkpoint where the grid has it, and the reference rules as the bars
    that a learned method has to clear."""
    from repro.report.tables import PAPER_TABLE_IV, seed_summary

    last = {r.name: max(r.ds.checkpoints) if r.ds.checkpoints else None for r in regimes}
    paper_at = max(PAPER_TABLE_IV[PAPER_METHODS[0]])
    titles = [_title(r) for r in regimes]
    lines = [
        "| method | paper (Table IV) | " + " | ".join(titles) + " |",
        "|---|---:|" + "---:|" * len(regimes),
    ]
    for method in PAPER_METHODS:
        paper = PAPER_TABLE_IV[method][paper_at]
        cells = [_result(*paper)]
        for r in regimes:
            ps = r.per_seed
            summary = seed_summary(ps[(ps["method"] == method) & (ps["episodes"] == last[r.name])])
            cells.append(_result(summary["success_rate"], summary["time_to_goal_s"]))
        lines.append(f"| {method_label(method)} | " + " | ".join(cells) + " |")
    for rule in REFERENCE_RULES:
        cells = ["–"]
        for r in regimes:
            s = _rule(r, rule)
            cells.append("–" if s is None else _result(s.success_rate, s.time_to_goal_s))
        lines.append(f"| {method_label(rule)} | " + " | ".join(cells) + " |")
    episodes = sorted({e for e in last.values() if e is not None})
    seeds = sorted({len(r.ds.seeds) for r in regimes})
    lines += [
        "",
        "Each cell: success rate on the 100 fixed evaluation cases · mean time to goal over "
        f"the successful cases, after {'/'.join(map(str, episodes))} training episodes, mean "
        f"over {'/'.join(map(str, seeds))} seeds (95% intervals, per-seed values and tests: "
        "`paper_tables/table_iv.md` of each regime). The heading rule "
        "`a = clip(2 - round(phi / (pi/8)), 0, 4)` turns toward the goal and ignores the LiDAR; "
        "the clearance rule is the heading rule plus a LiDAR check that turns away from an "
        "obstacle in its path. Both are evaluated on the same cases in each regime's task. "
        "Generated by `make figures`.",
        "",
    ]
    return "\n".join(lines)
