"""Can we reach the paper's numbers? The ROBOTIS learning rule's screen, judged against
predictions fixed before any of its runs.

``make robotis-screen`` trains the paper's three methods with ``learner="robotis"``
(``repro.config.LEARNERS``: the ROBOTIS example's training rule) in the paper's loop
(``profile="ros_gazebo"``), stage 1, seeds 200-202, 1000 episodes, evaluated at 500 and
1000 on the stage's 100 cases, into ``<data>/robotis_screen/``; the reference rules
(``repro.schema.REFERENCE_RULES``) are evaluated in the same task
(``baselines/<rule>_skip<k>.csv``). The predictions:

- P1: at 500 episodes, at least two of the three methods have a mean success rate in
  [20%, 55%] (the paper: 26-48%);
- P2: DQN's ``mean_max_q``, averaged over episodes 1-500 and over seeds, is negative (the
  paper's Fig. 7a);
- P3: at 1000 episodes the mean success orders dqn_gru_skip > dqn_gru > dqn (the paper:
  65 > 49 > 32%).

The rule: if P1 or P2 holds, a confirmatory grid with the ROBOTIS rule follows (3000
episodes, seeds 0-4) and a screen of which element matters; otherwise the screen is the
result. Exploratory either way: three seeds decide nothing alone.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from repro import layout
from repro.report.data import load
from repro.report.tables import PAPER_TABLE_IV, fmt_value, per_seed_eval
from repro.schema import PAPER_METHODS, REFERENCE_RULES, method_label

DIR = layout.ROBOTIS_SCREEN
SEED_LIST = tuple(range(200, 203))
SEEDS = f"{SEED_LIST[0]}-{SEED_LIST[-1]}"
N_SEEDS = len(SEED_LIST)
CHECKPOINTS = (500, 1000)
P1_BAND = (0.20, 0.55)
P2_EPISODES = 500


screen_dir = layout.robotis_screen_dir


def has_robotis_screen(data_dir: str | Path) -> bool:
    return (screen_dir(data_dir) / layout.RUNS).is_dir()


def reference_rule_path(data_dir: str | Path, policy: str, skip: int) -> Path:
    return screen_dir(data_dir) / layout.BASELINES / f"{policy}_skip{skip}.csv"


def summary(data_dir: str | Path) -> tuple[pd.DataFrame, dict[str, float]]:
    """Per method and checkpoint: seeds, mean success and time to goal over seeds; and per
    method with every seed of the screen, the mean of ``mean_max_q`` over training episodes
    1-500 and seeds."""
    ds = load(screen_dir(data_dir))
    per_seed = per_seed_eval(ds)
    rows = []
    for (method, episodes), g in per_seed.groupby(["method", "episodes"], sort=False):
        rows.append(
            {
                "method": method,
                "episodes": int(episodes),
                "seeds": len(g),
                "success_rate": float(g["success_rate"].mean()),
                "time_to_goal_s": float(g["time_to_goal_s"].mean()),
            }
        )
    max_q = {}
    for method in PAPER_METHODS:
        runs = [r for r in ds.runs_of(method) if r.episodes is not None]
        early = [r.episodes.loc[r.episodes["episode"] <= P2_EPISODES, "mean_max_q"] for r in runs]
        if len(early) == N_SEEDS and all(len(e) == P2_EPISODES for e in early):
            max_q[method] = float(sum(e.mean() for e in early) / len(early))
    return pd.DataFrame(rows), max_q


def _success(table: pd.DataFrame, method: str, episodes: int) -> float:
    """A method's mean success over the screen's seeds; NaN until every seed has it."""
    if table.empty:  # a screen with no evaluation yet: no columns either
        return math.nan
    sel = table[(table["method"] == method) & (table["episodes"] == episodes)]
    whole = len(sel) and int(sel["seeds"].iloc[0]) == N_SEEDS
    return float(sel["success_rate"].iloc[0]) if whole else math.nan


def _ordered(values: list[float]) -> bool | None:
    """Whether ``values`` strictly decrease; decided as soon as two finished ones are out of
    order (ties do not order), whatever an unfinished one does; else None until all are in."""
    done = [(i, v) for i, v in enumerate(values) if math.isfinite(v)]
    if any(a <= b for k, (_, a) in enumerate(done) for _, b in done[k + 1 :]):
        return False
    return True if len(done) == len(values) else None


def predictions(table: pd.DataFrame, max_q: dict[str, float]) -> list[dict]:
    """P1-P3 with the numbers they rest on (each method's mean over all the screen's seeds);
    ``holds`` is None while the data could still go either way. P1 is decided once two
    methods are in the band, or once too few methods are left that could be; P3 once two
    finished methods are out of its order."""
    at500 = {m: _success(table, m, 500) for m in PAPER_METHODS}
    at1000 = {m: _success(table, m, 1000) for m in PAPER_METHODS}
    in_band = [m for m, v in at500.items() if P1_BAND[0] <= v <= P1_BAND[1]]
    open_500 = [m for m, v in at500.items() if not math.isfinite(v)]
    p1 = True if len(in_band) >= 2 else (False if len(in_band) + len(open_500) < 2 else None)
    q = max_q.get("dqn", math.nan)
    order = [at1000[m] for m in ("dqn_gru_skip", "dqn_gru", "dqn")]
    pct = lambda v: f"{100 * v:.0f}%" if math.isfinite(v) else "not finished"  # noqa: E731
    return [
        {
            "prediction": "P1",
            "statement": "at 500 episodes at least two methods have mean success in [20%, 55%]",
            "numbers": ", ".join(f"{m} {pct(v)}" for m, v in at500.items()),
            "holds": p1,
        },
        {
            "prediction": "P2",
            "statement": "DQN's mean max-Q over episodes 1-500 and seeds is negative",
            "numbers": fmt_value(q, ".2f"),
            "holds": bool(q < 0) if math.isfinite(q) else None,
        },
        {
            "prediction": "P3",
            "statement": "at 1000 episodes dqn_gru_skip > dqn_gru > dqn in mean success",
            "numbers": " vs ".join(pct(v) for v in order),
            "holds": _ordered(order),
        },
    ]


def reference_rules(data_dir: str | Path) -> dict[str, dict]:
    """Each reference rule's Table IV numbers in the screen's task (those evaluated)."""
    out = {}
    for name, (policy, skip) in REFERENCE_RULES.items():
        path = reference_rule_path(data_dir, policy, skip)
        if path.exists():
            results = pd.read_csv(path)
            ok = results["success"] == 1
            out[name] = {
                "success_rate": float(ok.mean()),
                "time_to_goal_s": float(results.loc[ok, "time_to_goal_s"].mean()),
            }
    return out


def verdict(preds: list[dict]) -> str:
    p1, p2 = preds[0]["holds"], preds[1]["holds"]
    if p1 is None or p2 is None:
        return "incomplete: the screen has not finished"
    if p1 or p2:
        return (
            "P1 or P2 holds: the rule calls for the confirmatory grid with the ROBOTIS learner "
            "and the screen of its elements"
        )
    return (
        "neither P1 nor P2 holds: the ROBOTIS learning rule does not explain the paper's "
        "numbers; the screen is the result"
    )


def markdown(data_dir: str | Path) -> str:
    table, max_q = summary(data_dir)
    preds = predictions(table, max_q)
    rule = reference_rules(data_dir)
    lines = [
        "# Can we reach the paper's numbers? The ROBOTIS learning rule (screen, exploratory)",
        "",
        f"The paper's three methods trained with the ROBOTIS example's learning rule "
        f"(`learner=robotis`), in the paper's loop on stage 1, seeds {SEEDS}, evaluated on "
        "the stage's 100 cases. Predictions and rule fixed before any run "
        "(`repro/report/robotis.py`).",
        "",
        "| method | episodes | seeds | success | time to goal, s "
        "| paper: success | paper: time, s |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table.itertuples():
        paper = PAPER_TABLE_IV.get(r.method, {}).get(r.episodes, (math.nan, math.nan))
        lines.append(
            f"| {method_label(r.method)} | {r.episodes} | {r.seeds} | "
            f"{100 * r.success_rate:.0f}% | {fmt_value(r.time_to_goal_s, '.1f')} | "
            f"{fmt_value(100 * paper[0], '.0f')}% | {fmt_value(paper[1], '.1f')} |"
        )
    for name, s in rule.items():
        lines.append(
            f"| {method_label(name)} | - | - | {100 * s['success_rate']:.0f}% | "
            f"{fmt_value(s['time_to_goal_s'], '.1f')} | | |"
        )
    lines += ["", "| prediction | statement | numbers | verdict |", "|---|---|---|---|"]
    for p in preds:
        holds = "-" if p["holds"] is None else ("holds" if p["holds"] else "does not hold")
        lines.append(f"| {p['prediction']} | {p['statement']} | {p['numbers']} | {holds} |")
    lines += [
        "",
        f"Mean max-Q over training episodes 1-{P2_EPISODES} (per episode, the mean over its "
        "steps of max_a Q of the online net; the ROBOTIS log shows one replay sample's instead): "
        + ", ".join(f"{method_label(m)} {v:.2f}" for m, v in max_q.items())
        + ".",
        "",
        f"**Rule:** {verdict(preds)}.",
        "",
    ]
    return "\n".join(lines)


def write(data_dir: str | Path, tables_dir: Path, write_text) -> None:
    table, max_q = summary(data_dir)
    preds = predictions(table, max_q)
    write_text(tables_dir / "robotis_screen.md", markdown(data_dir))
    write_text(
        tables_dir / "robotis_screen.json",
        json.dumps({"predictions": preds, "verdict": verdict(preds)}, indent=2, sort_keys=True)
        + "\n",
    )
