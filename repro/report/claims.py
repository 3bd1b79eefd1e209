"""The paper's claims, one by one, tested on the data (``paper_tables/claims.md``).

Each claim compares per-seed numbers between methods with Welch's t-test and the exact
permutation test (``stats.PRIMARY_TEST`` is the primary one, declared in ``stats``); the
p-values of a claim's family (its pairs of one measure at one checkpoint) are
Holm-corrected. A verdict says whether the difference has the paper's direction and whether
it is significant at 0.05 after correction ("borderline" near it: ``stats.is_borderline``).
Each claim's primary endpoint is its first measure at the last checkpoint; the other rows
are labelled exploratory.

Claims (Section III.B, Table IV, Fig. 6, Fig. 7):
  C1  success rate: dqn_gru_skip > dqn_gru > dqn at 500, 1000 and 3000 episodes
  C2  time to goal: dqn_gru_skip < dqn_gru < dqn at the same checkpoints
  C3  Fig. 6, "the total reward tends to less diverge": fewer collisions during training
      with the GRU and skipping than with DQN alone (collision fraction of the episodes
      after epsilon reaches its floor, and the spread of total reward there)
  C4  Fig. 7, "the Q-value of the proposed algorithm is increased faster than the DQN
      alone": mean max-Q over the first 500 episodes, and the episode at which the smoothed
      max-Q first reaches 90% of its final level
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from repro.report import stats
from repro.report.data import Dataset
from repro.report.tables import fmt_value

PAIRS = [("dqn_gru_skip", "dqn_gru"), ("dqn_gru_skip", "dqn"), ("dqn_gru", "dqn")]
EPSILON_FLOOR_EPISODE = 300  # 0.99**299 < 0.05: epsilon is at its floor from here on
COLUMNS = [
    "claim",
    "measure",
    "episodes",
    "endpoint",  # "primary" (the claim's last checkpoint, first measure) or "exploratory"
    "better",
    "worse",
    "mean_better",
    "mean_worse",
    "paper_direction",
    "t",
    "p",
    "p_holm",  # Welch's, Holm over the row's family
    "p_permutation",
    "p_permutation_holm",  # the exact permutation test's, Holm over the row's family
    "cohens_d",
    "d_note",  # why no d (pooled SD below stats.d_floor), else ""
    "n_better",
    "n_worse",
    "family",  # the Holm family the row's p values belong to
    "verdict",
]


def _per_seed_training(ds: Dataset, measure) -> dict[str, np.ndarray]:
    out = {}
    for method in ds.methods:
        values = [
            measure(run.episodes)
            for run in ds.runs_of(method)
            if run.episodes is not None and len(run.episodes)
        ]
        out[method] = np.array([v for v in values if np.isfinite(v)], dtype=float)
    return out


def late_episodes(ep: pd.DataFrame) -> pd.DataFrame:
    """The episodes after epsilon reaches its floor: C3's window (and the training table's)."""
    return ep[ep["episode"] >= EPSILON_FLOOR_EPISODE]


def collision_fraction(ep: pd.DataFrame) -> float:
    late = late_episodes(ep)
    return float(late["collided"].mean()) if len(late) else math.nan


def _reward_spread(ep: pd.DataFrame) -> float:
    late = late_episodes(ep)
    return float(late["total_reward"].std(ddof=1)) if len(late) > 1 else math.nan


def _reward_cv(ep: pd.DataFrame) -> float:
    """Spread relative to level (SD / |mean|): a method with lower reward has a smaller SD for
    that reason alone."""
    late = late_episodes(ep)["total_reward"]
    if len(late) < 2 or late.mean() == 0:
        return math.nan
    return float(late.std(ddof=1) / abs(late.mean()))


def _early_max_q(ep: pd.DataFrame) -> float:
    early = ep[ep["episode"] <= 500]
    return float(early["mean_max_q"].mean()) if len(early) else math.nan


def _rise_episode(ep: pd.DataFrame, window: int = 50, level: float = 0.9) -> float:
    """First episode at which the moving average of max-Q reaches `level` of its final value
    (mean of the last 100 episodes). Lower = faster."""
    q = ep["mean_max_q"].rolling(window, min_periods=1).mean().to_numpy()
    final = float(ep["mean_max_q"].iloc[-100:].mean())
    if not math.isfinite(final) or final <= 0:
        return math.nan
    hit = np.flatnonzero(q >= level * final)
    return float(ep["episode"].iloc[hit[0]]) if hit.size else math.nan


def _verdict(
    diff_sign_matches: bool, p_holm: float, a: np.ndarray, b: np.ndarray, p_other=math.nan
) -> str:
    """The verdict from the primary test's Holm p (``p_holm``); ``p_other`` is the other
    test's, for "borderline" (``stats.is_borderline``)."""
    constant = a.size >= 2 and b.size >= 2 and np.ptp(a) == 0 and np.ptp(b) == 0
    if constant and a[0] == b[0]:
        return "no difference (every seed equal)"
    direction = "paper's direction" if diff_sign_matches else "opposite direction"
    if not math.isfinite(p_holm):
        # No test where neither group varies; with enough seeds that is a plain fact.
        return f"{direction}, no variance" if constant else "not testable"
    if stats.is_borderline(p_holm, p_other):
        return f"borderline, {direction}"
    if diff_sign_matches:
        return "supported" if p_holm < stats.ALPHA else "paper's direction, not significant"
    return "contradicted" if p_holm < stats.ALPHA else "opposite direction, not significant"


def _primary(row: dict) -> tuple[float, float]:
    """(primary Holm p, the other test's Holm p), by ``stats.PRIMARY_TEST``."""
    return stats.primary_and_other(row["p_holm"], row["p_permutation_holm"])


def _family_name(claim: str, measure: str, episodes, pairs) -> str:
    return f"{claim} {measure} at {episodes}: Holm over {len(pairs)}"


def _compare(pairs, samples, measure: str = "") -> list[dict]:
    """Per pair (a, b) of per-seed samples: Welch's t-test and the exact permutation test,
    each Holm-corrected over the pairs (one family); Cohen's d where the pooled SD reaches
    ``stats.d_floor`` of ``measure`` (else nan and ``d_note``): a, b, mean_a, mean_b, t, p,
    p_holm, p_permutation, p_permutation_holm, cohens_d, d_note, n_a, n_b."""
    rows = []
    for a_name, b_name in pairs:
        a, b = samples.get(a_name, np.array([])), samples.get(b_name, np.array([]))
        rows.append(
            {
                "a": a_name,
                "b": b_name,
                "mean_a": float(a.mean()) if a.size else math.nan,
                "mean_b": float(b.mean()) if b.size else math.nan,
                **stats.two_sample(a, b, measure),
                "n_a": a.size,
                "n_b": b.size,
            }
        )
    return _holm_both(rows)


def _holm_both(rows: list[dict]) -> list[dict]:
    for key in ("p", "p_permutation"):
        adjusted = stats.holm([r[key] for r in rows])
        for r, ph in zip(rows, adjusted, strict=True):
            r["p_holm" if key == "p" else "p_permutation_holm"] = float(ph)
    return rows


def _row(claim, measure, episodes, endpoint, family, c, higher_is_better, a, b) -> dict:
    diff = c["mean_a"] - c["mean_b"]
    matches = (diff > 0) if higher_is_better else (diff < 0)
    primary, other = _primary(c)
    return {
        "claim": claim,
        "measure": measure,
        "episodes": episodes,
        "endpoint": endpoint,
        "better": c["a"],
        "worse": c["b"],
        "mean_better": c["mean_a"],
        "mean_worse": c["mean_b"],
        "paper_direction": ">" if higher_is_better else "<",
        **{k: c[k] for k in ("t", "p", "p_holm", "p_permutation", "p_permutation_holm")},
        "cohens_d": c["cohens_d"],
        "d_note": c["d_note"],
        "n_better": c["n_a"],
        "n_worse": c["n_b"],
        "family": family,
        "verdict": _verdict(bool(matches), primary, a, b, other),
    }


def _family(claim, measure, episodes, samples, higher_is_better, pairs=PAIRS, endpoint="primary"):
    family = _family_name(claim, measure, episodes, pairs)
    rows = []
    for c in _compare(pairs, samples, measure):
        a, b = samples.get(c["a"], np.array([])), samples.get(c["b"], np.array([]))
        rows.append(_row(claim, measure, episodes, endpoint, family, c, higher_is_better, a, b))
    return rows


PAIRED_TIME = "time to goal, paired over the cases both solve"


def paired_time_differences(cases: dict, a: str, b: str, checkpoint: int) -> pd.DataFrame:
    """Per seed k that both methods have: A's and B's mean time to goal over the cases that
    seed k of A and seed k of B both solve, and their difference (A - B); a seed pair with
    no common success is left out. ``cases``: ``case_results``."""
    rows = []
    ea, eb = cases.get(a, {}), cases.get(b, {})
    for seed, ckpt in sorted(k for k in ea if k[1] == checkpoint and k in eb):
        x = ea[(seed, ckpt)].set_index("case")
        y = eb[(seed, ckpt)].set_index("case")
        both = x.index[(x["success"] == 1) & (y["success"].reindex(x.index) == 1)]
        if len(both):
            ta = float(x.loc[both, "time_to_goal_s"].mean())
            tb = float(y.loc[both, "time_to_goal_s"].mean())
            rows.append({"seed": seed, "cases": len(both), "a": ta, "b": tb, "diff": ta - tb})
    return pd.DataFrame(rows, columns=["seed", "cases", "a", "b", "diff"])


def _paired_time_family(cases, checkpoint, pairs, claim="C2") -> list[dict]:
    """C2 on the paired time to goal (exploratory): per seed pair the mean difference over
    the common successes; paired t-test and exact sign-flip test over the seed pairs."""
    rows = []
    for a_name, b_name in pairs:
        d = paired_time_differences(cases, a_name, b_name, checkpoint)
        diffs = d["diff"].to_numpy(dtype=float)
        t, p = stats.one_sample(diffs, 0.0)
        d_shown, note = stats.cohens_d_shown("time_to_goal_s", d["a"], d["b"])
        rows.append(
            {
                "a": a_name,
                "b": b_name,
                "mean_a": float(d["a"].mean()) if len(d) else math.nan,
                "mean_b": float(d["b"].mean()) if len(d) else math.nan,
                "t": t,
                "p": p,
                "p_permutation": stats.sign_flip_test(diffs),
                "cohens_d": d_shown,
                "d_note": note,
                "n_a": len(d),
                "n_b": len(d),
                "_diffs": diffs,
            }
        )
    family = _family_name(claim, PAIRED_TIME, checkpoint, pairs) + " (paired tests)"
    out = []
    for c in _holm_both(rows):
        diffs = c.pop("_diffs")
        zero = np.zeros_like(diffs)
        out.append(
            _row(claim, PAIRED_TIME, checkpoint, "exploratory", family, c, False, diffs, zero)
        )
    return out


def case_results(ds: Dataset, extra: dict | None = None) -> dict:
    """method -> (seed, checkpoint) -> that evaluation's case rows (``ds``'s runs, and
    ``extra``'s, e.g. the runs evaluated without skipping)."""
    out: dict = {}
    for (method, seed), run in ds.runs.items():
        for ckpt, ev in run.evals.items():
            out.setdefault(method, {})[(int(seed), int(ckpt))] = ev
    for method, evals in (extra or {}).items():
        out[method] = dict(evals)
    return out


def claims_table(
    ds: Dataset,
    per_seed: pd.DataFrame,
    without_skipping: pd.DataFrame | None = None,
    without_skipping_cases: dict | None = None,
) -> pd.DataFrame:
    """Every claim's rows. ``without_skipping`` (per-seed rows like ``per_seed``, from
    ``conditions.without_skipping_per_seed``) adds C1 and C2 of ``dqn_gru_skip`` evaluated
    without skipping against ``dqn_gru`` and ``dqn``, one family of their own."""
    rows = []
    last = max(ds.checkpoints) if ds.checkpoints else None
    cases = case_results(ds, without_skipping_cases)
    extra = without_skipping if without_skipping is not None else per_seed.iloc[:0]
    ns = without_skipping_key("dqn_gru_skip")
    both = pd.concat([per_seed, extra], ignore_index=True) if len(extra) else per_seed
    for ckpt in ds.checkpoints:
        at = both[both["episodes"] == ckpt] if len(both) else both
        endpoint = "primary" if ckpt == last else "exploratory"
        for claim, column, higher in (
            ("C1", "success_rate", True),
            ("C2", "time_to_goal_s", False),
        ):
            samples = {}
            for m in set(ds.methods) | set(extra["method"]):
                v = at.loc[at["method"] == m, column].to_numpy(dtype=float) if len(at) else []
                samples[m] = np.asarray(v, dtype=float)[np.isfinite(v)]
            rows += _family(claim, column, ckpt, samples, higher, endpoint=endpoint)
            if claim == "C2":
                rows += _paired_time_family(cases, ckpt, PAIRS)
            if ns in samples:
                pairs = [(ns, "dqn_gru"), (ns, "dqn")]
                rows += _family(claim, column, ckpt, samples, higher, pairs, endpoint)
                if claim == "C2":
                    rows += _paired_time_family(cases, ckpt, pairs)
    proposed_vs_dqn = [("dqn_gru_skip", "dqn"), ("dqn_gru", "dqn")]
    for claim, measure, episodes, fn, higher, endpoint in (
        ("C3", f"collision fraction, episodes >= {EPSILON_FLOOR_EPISODE}", "all",
         collision_fraction, False, "primary"),
        ("C3", f"std of total reward, episodes >= {EPSILON_FLOOR_EPISODE}", "all",
         _reward_spread, False, "exploratory"),
        ("C3", f"CV of total reward (SD / |mean|), episodes >= {EPSILON_FLOOR_EPISODE}", "all",
         _reward_cv, False, "exploratory"),
        ("C4", "mean max-Q, episodes 1-500", "1-500", _early_max_q, True, "primary"),
        ("C4", "episode where smoothed max-Q reaches 90% of final", "all", _rise_episode,
         False, "exploratory"),
    ):  # fmt: skip
        samples = _per_seed_training(ds, fn)
        rows += _family(claim, measure, episodes, samples, higher, proposed_vs_dqn, endpoint)
    return pd.DataFrame(rows, columns=COLUMNS)


def without_skipping_key(method: str) -> str:
    """The claims' and tables' name of ``method``'s runs evaluated with skip 1."""
    return f"{method}, evaluated without skipping"


# The ablations' comparisons (not in the paper): (A, B, what A - B isolates).
ATTRIBUTION = [
    ("dqn_gru", "dqn_stack", "recurrence (GRU vs the same 4 observations stacked)"),
    ("dqn_stack", "dqn_nodrop", "history (4 stacked observations vs 1)"),
    ("dqn_nodrop", "dqn", "no dropout (vs ROBOTIS dropout 0.2)"),
    ("dqn_skip", "dqn", "skipping without the GRU"),
    ("dqn_gru_skip", "dqn_gru", "skipping with the GRU"),
]
ATTRIBUTION_COLUMNS = [
    "measure",
    "episodes",
    "endpoint",
    "a",
    "b",
    "isolates",
    "mean_a",
    "mean_b",
    "t",
    "p",
    "p_holm",
    "p_permutation",
    "p_permutation_holm",
    "cohens_d",
    "d_note",
    "n_a",
    "n_b",
    "family",
    "verdict",
]


def _attribution_family(measure, episodes, samples, pairs) -> list[dict]:
    isolates = {(a, b): why for a, b, why in pairs}
    family = f"ablations {measure} at {episodes}: Holm over {len(pairs)}"
    rows = []
    for c in _compare([(a, b) for a, b, _ in pairs], samples, measure):
        a, b = samples.get(c["a"], np.array([])), samples.get(c["b"], np.array([]))
        primary, other = _primary(c)
        constant = a.size >= 2 and b.size >= 2 and np.ptp(a) == 0 and np.ptp(b) == 0
        if constant and a[0] == b[0]:
            verdict = "no difference (every seed equal)"
        elif math.isfinite(primary):
            word = "higher" if c["mean_a"] > c["mean_b"] else "lower"
            if stats.is_borderline(primary, other):
                verdict = f"borderline, A {word}"
            else:
                verdict = f"A {word}" if primary < stats.ALPHA else "no significant difference"
        elif constant:
            verdict = "no variance"
        else:
            verdict = "not testable"
        endpoint = "exploratory"  # the ablations are not the paper's claims
        rows.append(
            {
                "measure": measure,
                "episodes": episodes,
                "endpoint": endpoint,
                "isolates": isolates[(c["a"], c["b"])],
                "family": family,
                "verdict": verdict,
                **c,
            }
        )
    return rows


def attribution_table(ds: Dataset, per_seed: pd.DataFrame) -> pd.DataFrame:
    """The ablations' comparisons on C1-C4's measures (and the reward CV), Welch per seed,
    Holm over the comparisons of one measure; only pairs whose methods both have data."""
    pairs = [p for p in ATTRIBUTION if p[0] in ds.methods and p[1] in ds.methods]
    rows: list[dict] = []
    if not pairs:
        return pd.DataFrame(rows, columns=ATTRIBUTION_COLUMNS)
    for ckpt in ds.checkpoints:
        at = per_seed[per_seed["episodes"] == ckpt] if len(per_seed) else per_seed
        for column in ("success_rate", "time_to_goal_s"):
            samples = {}
            for m in ds.methods:
                v = at.loc[at["method"] == m, column].to_numpy(dtype=float) if len(at) else []
                samples[m] = np.asarray(v, dtype=float)[np.isfinite(v)]
            rows += _attribution_family(column, ckpt, samples, pairs)
    for measure, episodes, fn in (
        (f"collision fraction, episodes >= {EPSILON_FLOOR_EPISODE}", "all", collision_fraction),
        (f"std of total reward, episodes >= {EPSILON_FLOOR_EPISODE}", "all", _reward_spread),
        (f"CV of total reward, episodes >= {EPSILON_FLOOR_EPISODE}", "all", _reward_cv),
        ("mean max-Q, episodes 1-500", "1-500", _early_max_q),
        ("episode where smoothed max-Q reaches 90% of final", "all", _rise_episode),
    ):
        rows += _attribution_family(measure, episodes, _per_seed_training(ds, fn), pairs)
    return pd.DataFrame(rows, columns=ATTRIBUTION_COLUMNS)


def attribution_markdown(table: pd.DataFrame) -> str:
    lines = [
        "",
        "## Attribution from the ablations (not in the paper; exploratory)",
        "",
        "Each row compares two methods that differ in one thing (`isolates`). Per-seed values, "
        "Welch's t-test and the exact permutation test, each Holm-corrected over the "
        "comparisons of one measure at one checkpoint: a family of its own (`ablations ...`), "
        "not the claims' above, so a comparison that is also a claim (`dqn_gru_skip` vs "
        f"`dqn_gru`) has another Holm p here. Primary test: the {stats.PRIMARY_TEST} test; a "
        f"verdict needs its Holm p < {stats.ALPHA} (borderline as above).",
        "",
        "| measure | episodes | A | B | isolates | mean A | mean B | t | p Welch (Holm) "
        "| p permutation (Holm) | Cohen's d | seeds | Holm family | verdict |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.measure} | {r.episodes} | {r.a} | {r.b} | {r.isolates} | {_num(r.mean_a)} "
            f"| {_num(r.mean_b)} | {_num(r.t)} | {_num(r.p_holm)} | "
            f"{_num(r.p_permutation_holm)} | {_d_cell(r.cohens_d, r.d_note)} "
            f"| {r.n_a}/{r.n_b} | {r.family} | {r.verdict} |"
        )
    return "\n".join(lines) + "\n"


def _num(x) -> str:
    return fmt_value(x, ".3g", missing="-")


def _d_cell(d: float, note: str) -> str:
    return _num(d) if math.isfinite(d) else f"- ({note})" if note else "-"


def claims_markdown(table: pd.DataFrame) -> str:
    lines = [
        "# The paper's claims tested on our data",
        "",
        "Per-seed values (the seed is the unit). Two tests per comparison, each Holm-corrected "
        "within the row's family (named in the last column but one: the pairs of one measure "
        "at one checkpoint, so each comparison has one p per test): Welch's t-test and the "
        "exact permutation test of the difference in means over seeds (every split of the "
        f"seeds: 252 for 5 vs 5). **Primary test, declared before the p values were seen: "
        f"the {stats.PRIMARY_TEST} test**; a verdict needs its Holm p < {stats.ALPHA}. "
        f'"Borderline" where the primary Holm p is in [{stats.ALPHA}, '
        f"{stats.BORDERLINE_BELOW}) or the other test falls on the other side of "
        f"{stats.ALPHA}. `better`/`worse` name the paper's expected order. Endpoint: each "
        "claim's primary endpoint is its first measure at the last checkpoint; every other "
        "checkpoint or measure is exploratory. C2's verdict is the paper's measure (each "
        "seed's mean time over its own successes, as Table IV); the paired rows "
        f'("{PAIRED_TIME}", exploratory) compare seed k of A with seed k of B on the cases '
        "both solve (paired t-test and exact sign-flip test over the seed pairs). Cohen's d "
        "(pooled SD over seeds) only where the pooled SD reaches a floor: "
        f"{stats.D_FLOOR['success_rate']:g} for success rates (two cases of 100), "
        f"{stats.D_FLOOR['time_to_goal_s']:g} s for times (one control step), "
        f"{100 * stats.D_FLOOR_RELATIVE:g}% of the larger mean for other measures. "
        "Generated by `make figures` (`repro/report/claims.py`).",
        "",
        "| claim | measure | episodes | endpoint | paper expects | mean (expected better) | "
        "mean (expected worse) | t | p Welch (Holm) | p permutation (Holm) | Cohen's d "
        "| seeds | Holm family | verdict |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---|---|---|",
    ]
    for r in table.itertuples():
        measure = str(r.measure).replace("|", "\\|")
        family = str(r.family).replace("|", "\\|")
        lines.append(
            f"| {r.claim} | {measure} | {r.episodes} | {r.endpoint} | {r.better} "
            f"{r.paper_direction} {r.worse} | {_num(r.mean_better)} | {_num(r.mean_worse)} | "
            f"{_num(r.t)} | {_num(r.p_holm)} | {_num(r.p_permutation_holm)} | "
            f"{_d_cell(r.cohens_d, r.d_note)} | {r.n_better}/{r.n_worse} | {family} | "
            f"{r.verdict} |"
        )
    return "\n".join(lines) + "\n"
