"""The paper's claims, one by one, tested on the data (``paper_tables/claims.md``).

Each claim compares per-seed numbers between methods with Welch's t-test; the p-values of
a claim's family (its pairs) are Holm-corrected. A verdict says whether the difference has
the paper's direction and whether it is significant at 0.05 after correction.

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

PAIRS = [("dqn_gru_skip", "dqn_gru"), ("dqn_gru_skip", "dqn"), ("dqn_gru", "dqn")]
EPSILON_FLOOR_EPISODE = 300  # 0.99**299 < 0.05: epsilon is at its floor from here on
COLUMNS = [
    "claim",
    "measure",
    "episodes",
    "better",
    "worse",
    "mean_better",
    "mean_worse",
    "paper_direction",
    "t",
    "p",
    "p_holm",
    "cohens_d",
    "n_better",
    "n_worse",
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


def _verdict(diff_sign_matches: bool, p_holm: float, a: np.ndarray, b: np.ndarray) -> str:
    if not math.isfinite(p_holm):
        # Welch is undefined when neither group varies; with enough seeds that is not
        # "untestable" but a plain fact, e.g. every seed of both methods at 100% success.
        if a.size >= 2 and b.size >= 2 and np.ptp(a) == 0 and np.ptp(b) == 0:
            if a[0] == b[0]:
                return "no difference (every seed equal)"
            direction = "paper's direction" if diff_sign_matches else "opposite direction"
            return f"{direction}, no variance"
        return "not testable"
    if diff_sign_matches:
        return "supported" if p_holm < 0.05 else "paper's direction, not significant"
    return "contradicted" if p_holm < 0.05 else "opposite direction, not significant"


def _compare(pairs, samples) -> list[dict]:
    """Welch per pair (a, b) of per-seed samples, Holm over the pairs: a, b, mean_a, mean_b,
    t, p, p_holm, cohens_d, n_a, n_b."""
    rows = []
    for a_name, b_name in pairs:
        a, b = samples.get(a_name, np.array([])), samples.get(b_name, np.array([]))
        t, p = stats.welch(a, b)
        rows.append(
            {
                "a": a_name,
                "b": b_name,
                "mean_a": float(a.mean()) if a.size else math.nan,
                "mean_b": float(b.mean()) if b.size else math.nan,
                "t": t,
                "p": p,
                "cohens_d": stats.cohens_d(a, b),
                "n_a": a.size,
                "n_b": b.size,
            }
        )
    for r, ph in zip(rows, stats.holm([r["p"] for r in rows]), strict=True):
        r["p_holm"] = float(ph)
    return rows


def _family(claim, measure, episodes, samples, higher_is_better, pairs=PAIRS):
    rows = []
    for c in _compare(pairs, samples):
        diff = c["mean_a"] - c["mean_b"]
        matches = (diff > 0) if higher_is_better else (diff < 0)
        a, b = samples.get(c["a"], np.array([])), samples.get(c["b"], np.array([]))
        rows.append(
            {
                "claim": claim,
                "measure": measure,
                "episodes": episodes,
                "better": c["a"],
                "worse": c["b"],
                "mean_better": c["mean_a"],
                "mean_worse": c["mean_b"],
                "paper_direction": ">" if higher_is_better else "<",
                "t": c["t"],
                "p": c["p"],
                "p_holm": c["p_holm"],
                "cohens_d": c["cohens_d"],
                "n_better": c["n_a"],
                "n_worse": c["n_b"],
                "verdict": _verdict(bool(matches), c["p_holm"], a, b),
            }
        )
    return rows


def claims_table(ds: Dataset, per_seed: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for ckpt in ds.checkpoints:
        at = per_seed[per_seed["episodes"] == ckpt] if len(per_seed) else per_seed
        for claim, column, higher in (
            ("C1", "success_rate", True),
            ("C2", "time_to_goal_s", False),
        ):
            samples = {}
            for m in ds.methods:
                v = at.loc[at["method"] == m, column].to_numpy(dtype=float) if len(at) else []
                samples[m] = np.asarray(v, dtype=float)[np.isfinite(v)]
            rows += _family(claim, column, ckpt, samples, higher)
    proposed_vs_dqn = [("dqn_gru_skip", "dqn"), ("dqn_gru", "dqn")]
    rows += _family(
        "C3",
        f"collision fraction, episodes >= {EPSILON_FLOOR_EPISODE}",
        "all",
        _per_seed_training(ds, collision_fraction),
        False,
        proposed_vs_dqn,
    )
    rows += _family(
        "C3",
        f"std of total reward, episodes >= {EPSILON_FLOOR_EPISODE}",
        "all",
        _per_seed_training(ds, _reward_spread),
        False,
        proposed_vs_dqn,
    )
    rows += _family(
        "C3",
        f"CV of total reward (SD / |mean|), episodes >= {EPSILON_FLOOR_EPISODE}",
        "all",
        _per_seed_training(ds, _reward_cv),
        False,
        proposed_vs_dqn,
    )
    rows += _family(
        "C4",
        "mean max-Q, episodes 1-500",
        "1-500",
        _per_seed_training(ds, _early_max_q),
        True,
        proposed_vs_dqn,
    )
    rows += _family(
        "C4",
        "episode where smoothed max-Q reaches 90% of final",
        "all",
        _per_seed_training(ds, _rise_episode),
        False,
        proposed_vs_dqn,
    )
    return pd.DataFrame(rows, columns=COLUMNS)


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
    "a",
    "b",
    "isolates",
    "mean_a",
    "mean_b",
    "t",
    "p",
    "p_holm",
    "cohens_d",
    "n_a",
    "n_b",
    "verdict",
]


def _attribution_family(measure, episodes, samples, pairs) -> list[dict]:
    isolates = {(a, b): why for a, b, why in pairs}
    rows = []
    for c in _compare([(a, b) for a, b, _ in pairs], samples):
        a, b = samples.get(c["a"], np.array([])), samples.get(c["b"], np.array([]))
        if math.isfinite(c["p_holm"]):
            word = "higher" if c["mean_a"] > c["mean_b"] else "lower"
            verdict = f"A {word}" if c["p_holm"] < 0.05 else "no significant difference"
        elif a.size >= 2 and b.size >= 2 and np.ptp(a) == 0 and np.ptp(b) == 0:
            verdict = "no difference (every seed equal)" if a[0] == b[0] else "no variance"
        else:
            verdict = "not testable"
        rows.append(
            {
                "measure": measure,
                "episodes": episodes,
                "isolates": isolates[(c["a"], c["b"])],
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
        "## Attribution from the ablations (not in the paper)",
        "",
        "Each row compares two methods that differ in one thing (`isolates`). Per-seed values, "
        "Welch's t-test, Holm correction over the comparisons of one measure at one checkpoint; "
        "a verdict needs Holm p < 0.05.",
        "",
        "| measure | episodes | A | B | isolates | mean A | mean B | Welch t | p (Holm) "
        "| Cohen's d | seeds | verdict |",
        "|---|---|---|---|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.measure} | {r.episodes} | {r.a} | {r.b} | {r.isolates} | {_fmt(r.mean_a)} "
            f"| {_fmt(r.mean_b)} | {_fmt(r.t)} | {_fmt(r.p_holm)} | {_fmt(r.cohens_d)} "
            f"| {r.n_a}/{r.n_b} | {r.verdict} |"
        )
    return "\n".join(lines) + "\n"


def _fmt(x, spec=".3g") -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def claims_markdown(table: pd.DataFrame) -> str:
    lines = [
        "# The paper's claims tested on our data",
        "",
        "Per-seed values, Welch's t-test, Holm correction within each claim's family "
        "(the pairs of one measure at one checkpoint). `better`/`worse` name the paper's "
        "expected order; a verdict needs Holm p < 0.05. Generated by `make figures` "
        "(`repro/report/claims.py`).",
        "",
        "| claim | measure | episodes | paper expects | mean (expected better) | "
        "mean (expected worse) | Welch t | p (Holm) | Cohen's d | seeds | verdict |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {r.claim} | {r.measure} | {r.episodes} | {r.better} {r.paper_direction} "
            f"{r.worse} | {_fmt(r.mean_better)} | {_fmt(r.mean_worse)} | {_fmt(r.t)} | "
            f"{_fmt(r.p_holm)} | {_fmt(r.cohens_d)} | {r.n_better}/{r.n_worse} | "
            f"{r.verdict} |"
        )
    return "\n".join(lines) + "\n"
