"""Which goals do the stage-3 agents reach, against the heading rule's? (REPRODUCTION.md, stage 3)

Reads committed CSVs only: each run's per-case evaluation at its last checkpoint
(data/ros_gazebo_stage3/runs/<method>/seed<k>/eval_3000.csv) and the heading rule's on the
same 100 cases in the same task (the conditions sweep's
data/conditions/ros_gazebo_stage3/baselines/heading_rule/seed0/eval_0.csv).

    python tools/stage3_goals.py [--data data]
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from repro.schema import ABLATION_METHODS, PAPER_METHODS

CHECKPOINT = 3000


def bearing_deg(cases: pd.DataFrame) -> pd.Series:
    """|angle| of the goal from the robot's start heading (+x), degrees: 0 ahead, 180 behind."""
    return np.degrees(np.abs(np.arctan2(cases.goal_y, cases.goal_x)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("data"))
    args = parser.parse_args()

    rule_file = "conditions/ros_gazebo_stage3/baselines/heading_rule/seed0/eval_0.csv"
    rule = pd.read_csv(args.data / rule_file).set_index("case")
    rule_solved = rule.success == 1
    print(
        f"heading rule: {rule_solved.sum()} of {len(rule)} cases solved; goal distance "
        f"{rule.goal_distance_m[rule_solved].mean():.2f} m (solved) vs "
        f"{rule.goal_distance_m[~rule_solved].mean():.2f} m (failed)"
    )

    rows = []
    for method in PAPER_METHODS + ABLATION_METHODS:
        runs = sorted((args.data / "ros_gazebo_stage3" / "runs" / method).glob("seed*"))
        for run in runs:
            ev = pd.read_csv(run / f"eval_{CHECKPOINT}.csv").set_index("case")
            assert ev.index.equals(rule.index), f"{run}: other cases than the rule's"
            solved = ev.success == 1
            rows.append(
                {
                    "method": method,
                    "seed": run.name,
                    "solved": solved.sum(),
                    "of_rule_solved": (solved & rule_solved).sum(),
                    "of_rule_failed": (solved & ~rule_solved).sum(),
                    "dist_solved_m": ev.goal_distance_m[solved].mean(),
                    "dist_failed_m": ev.goal_distance_m[~solved].mean(),
                }
            )
    per_seed = pd.DataFrame(rows)
    per_method = per_seed.groupby("method", sort=False).agg(
        seeds=("seed", "size"),
        solved=("solved", "mean"),
        of_rule_solved=("of_rule_solved", "mean"),
        of_rule_failed=("of_rule_failed", "mean"),
        dist_solved_m=("dist_solved_m", "mean"),
        dist_failed_m=("dist_failed_m", "mean"),
    )
    n_solved, n_failed = rule_solved.sum(), (~rule_solved).sum()
    per_method["share_of_rule_solved"] = per_method.of_rule_solved / n_solved
    per_method["share_of_rule_failed"] = per_method.of_rule_failed / n_failed
    print(f"\nper method, mean over seeds at {CHECKPOINT} episodes (cases out of 100):")
    print(per_method.round(2).to_string())

    # Per case over the GRU's seeds: which goals it reaches, by the rule's outcome.
    gru = [
        pd.read_csv(run / f"eval_{CHECKPOINT}.csv").set_index("case").success
        for run in sorted((args.data / "ros_gazebo_stage3" / "runs" / "dqn_gru").glob("seed*"))
    ]
    seeds_solving = pd.concat(gru, axis=1).sum(axis=1)
    cases = rule.assign(
        rule_solved=rule_solved, gru_seeds=seeds_solving, bearing_deg=bearing_deg(rule)
    )
    print(f"\n`dqn_gru`: cases by how many of its {len(gru)} seeds solve them")
    print(
        cases.groupby("gru_seeds")
        .agg(
            cases=("rule_solved", "size"),
            rule_solves=("rule_solved", "sum"),
            goal_distance_m=("goal_distance_m", "mean"),
            bearing_deg=("bearing_deg", "mean"),
        )
        .round(2)
        .to_string()
    )
    print("\n`dqn_gru` per seed:")
    print(per_seed[per_seed.method == "dqn_gru"].round(2).to_string(index=False))
    solved_by_any = cases.gru_seeds > 0
    print(
        f"solved by at least one `dqn_gru` seed: {solved_by_any.sum()} cases, "
        f"{(solved_by_any & rule_solved).sum()} of them the rule's; "
        f"the rule's solved cases: {list(cases.index[rule_solved])}"
    )


if __name__ == "__main__":
    main()
