"""The obstacle-stage screen (exploratory) and its selection rule, fixed before any result.

``make screen`` trains the paper's methods in the ROS-Gazebo loop on stages 2 and 3 for 500
episodes (seeds 100-102) into ``<data>/screen/ros_gazebo_stage<N>/``. The rule, fixed in
issue 17 before the screen ran:

1. keep the stages where at least one method's mean success at 500 episodes lies in
   [0.2, 0.8] (neither floor nor ceiling);
2. of those, choose the one where the heading rule's success in the conditions sweep
   (``ros_gazebo_stage<N>``) is lowest;
3. if neither stage qualifies, choose stage 2.

``screen.md`` reports the numbers and the choice, ``screen.json`` holds the choice that
``make obstacles`` reads.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from repro import layout
from repro.report import conditions, training
from repro.report.claims import EPSILON_FLOOR_EPISODE
from repro.report.data import load
from repro.report.tables import fmt_value, per_seed_eval
from repro.schema import method_label

STAGES = (2, 3)
CHECKPOINT = 500
BAND = (0.2, 0.8)
DEFAULT_STAGE = 2
SUMMARY_COLUMNS = [
    "stage",
    "method",
    "seeds",
    "success_rate",
    "heading_rule_success_rate",
    "training_goals",  # goals reached in training episodes 1-CHECKPOINT, mean over seeds
    "late_episode_length_s",  # mean training episode length from episode 300, over seeds
]


screen_dir = layout.screen_dir


def has_screen(data_dir: str | Path) -> bool:
    return any((screen_dir(data_dir, s) / layout.RUNS).is_dir() for s in STAGES)


def screen_summary(data_dir: str | Path) -> pd.DataFrame:
    """Per stage and method (``SUMMARY_COLUMNS``): seeds and mean success at 500 episodes, the
    heading rule's success under the stage's condition of the sweep (NaN where not run), and
    what training reached over the same seeds (goals in episodes 1-500; episode length from
    episode 300)."""
    rule = {}
    if conditions.has_conditions(data_dir):
        seeds = conditions.per_seed(data_dir)
        for s in STAGES:
            condition = layout.regime_name("ros_gazebo", s)
            sel = seeds[(seeds["condition"] == condition) & (seeds["method"] == "heading_rule")]
            rule[s] = float(sel["success_rate"].mean()) if len(sel) else math.nan
    rows = []
    for s in STAGES:
        d = screen_dir(data_dir, s)
        if not (d / layout.RUNS).is_dir():
            continue
        ds = load(d)
        per_seed = per_seed_eval(ds)
        at = per_seed[per_seed["episodes"] == CHECKPOINT] if len(per_seed) else per_seed
        outcomes = training.per_seed_outcomes(ds)
        for method, g in at.groupby("method", sort=False):
            # the training columns over the same seeds as the success column
            seeds = set(g["seed"])
            runs = [r for r in ds.runs_of(method) if r.seed in seeds and r.episodes is not None]
            late = outcomes[(outcomes["method"] == method) & outcomes["seed"].isin(seeds)]
            rows.append(
                {
                    "stage": s,
                    "method": method,
                    "seeds": len(g),
                    "success_rate": float(g["success_rate"].mean()),
                    "heading_rule_success_rate": rule.get(s, math.nan),
                    "training_goals": (
                        sum(_goals_until(r.episodes, CHECKPOINT) for r in runs) / len(runs)
                        if runs
                        else math.nan
                    ),
                    "late_episode_length_s": (
                        float(late["episode_length_s"].mean()) if len(late) else math.nan
                    ),
                }
            )
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


def _goals_until(episodes: pd.DataFrame, last: int) -> int:
    return int(episodes.loc[episodes["episode"] <= last, "goals_reached"].sum())


def choose_stage(summary: pd.DataFrame) -> tuple[int, str]:
    """The selection rule: (stage, why)."""
    qualifying = sorted(
        {int(r.stage) for r in summary.itertuples() if BAND[0] <= r.success_rate <= BAND[1]}
    )
    if not qualifying:
        return DEFAULT_STAGE, "no stage has a method with mean success in [0.2, 0.8]: stage 2"
    if len(qualifying) == 1:
        return qualifying[0], f"only stage {qualifying[0]} has a method in [0.2, 0.8]"
    rule = {
        s: summary.loc[summary["stage"] == s, "heading_rule_success_rate"].iloc[0]
        for s in qualifying
    }
    if not all(math.isfinite(v) for v in rule.values()):
        raise ValueError("both stages qualify, but the conditions sweep has no heading rule "
                         "result for them: run `make conditions` first")  # fmt: skip
    best = min(qualifying, key=lambda s: (rule[s], s))
    return best, (
        f"stages {qualifying} qualify; the heading rule is weakest on stage {best} "
        f"({', '.join(f'stage {s}: {100 * rule[s]:.0f}%' for s in qualifying)})"
    )


def screen_markdown(summary: pd.DataFrame, stage: int, why: str) -> str:
    lines = [
        "# Screen (exploratory): the paper's methods in the ROS-Gazebo loop on the obstacle stages",
        "",
        "Seeds 100-102, 500 episodes, success on the 100 Table IV cases of each stage. The "
        "selection rule was fixed before the screen ran (`repro/report/screen.py`). "
        "Exploratory: these runs are not part of any confirmatory test.",
        "",
        "Training columns, from `episodes.csv` (mean over the same seeds): the goals reached in "
        f"training episodes 1-{CHECKPOINT}, and the mean episode length from episode "
        f"{EPSILON_FLOOR_EPISODE} on. A goal stays after a collision or a time-out (the ROBOTIS "
        "rule), so a run that cannot reach its current goal meets the same goal in every "
        "following episode.",
        "",
        "| stage | method | seeds | success at 500 | heading rule (sweep) "
        f"| training goals, episodes 1-{CHECKPOINT} | training episode length, s |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in summary.itertuples():
        rule = (
            "-"
            if not math.isfinite(r.heading_rule_success_rate)
            else (f"{100 * r.heading_rule_success_rate:.0f}%")
        )
        lines.append(
            f"| {r.stage} | {method_label(r.method)} | {r.seeds} | "
            f"{100 * r.success_rate:.0f}% | {rule} | {fmt_value(r.training_goals, '.1f')} "
            f"| {fmt_value(r.late_episode_length_s, '.1f')} |"
        )
    lines += ["", f"**Chosen: stage {stage}** ({why}).", ""]
    return "\n".join(lines)


def write_screen(data_dir: str | Path, tables_dir: Path, write_text) -> None:
    summary = screen_summary(data_dir)
    stage, why = choose_stage(summary)
    write_text(tables_dir / "screen.md", screen_markdown(summary, stage, why))
    write_text(
        tables_dir / "screen.json",
        json.dumps({"chosen_stage": stage, "why": why}, indent=2, sort_keys=True) + "\n",
    )
