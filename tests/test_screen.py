"""The screen's selection rule (issue 17), fixed before the screen ran."""

import math

import pandas as pd

from repro.report.screen import choose_stage


def summary(rows):
    return pd.DataFrame(
        rows, columns=["stage", "method", "seeds", "success_rate", "heading_rule_success_rate"]
    )


def test_a_stage_qualifies_only_with_a_method_between_floor_and_ceiling():
    s = summary([(2, "dqn", 3, 0.95, 0.9), (2, "dqn_gru", 3, 1.0, 0.9), (3, "dqn", 3, 0.5, 0.95)])
    assert choose_stage(s)[0] == 3  # stage 2 sits at the ceiling


def test_of_two_qualifying_stages_the_heading_rule_decides():
    s = summary([(2, "dqn", 3, 0.3, 0.7), (3, "dqn", 3, 0.6, 0.4)])
    stage, why = choose_stage(s)
    assert stage == 3 and "weakest on stage 3" in why


def test_neither_qualifies_gives_stage_2():
    s = summary([(2, "dqn", 3, 0.05, math.nan), (3, "dqn", 3, 0.9, math.nan)])
    assert choose_stage(s)[0] == 2


def test_summary_counts_what_training_reached(tmp_path):
    """The training columns, recounted from the runs' episodes.csv: episodes 1-500 only, and
    only the seeds that the success column has (an unfinished run without its evaluation at
    500 is in neither)."""
    from test_report import METHODS, make_data, write_run

    from repro.report.screen import screen_markdown, screen_summary

    root = make_data(tmp_path / "screen" / "ros_gazebo_stage2", episodes=600)
    write_run(root / "runs" / "dqn" / "seed3", "dqn", 3, 50, checkpoints=(), manifest=False)
    table = screen_summary(tmp_path)
    assert list(table["method"]) == list(METHODS) and set(table["stage"]) == {2}
    assert set(table["seeds"]) == {3}
    for r in table.itertuples():
        eps = [pd.read_csv(root / f"runs/{r.method}/seed{s}/episodes.csv") for s in (0, 1, 2)]
        goals = sum(int(e.loc[e["episode"] <= 500, "goals_reached"].sum()) for e in eps) / 3
        length = sum(e.loc[e["episode"] >= 300, "sim_time_s"].mean() for e in eps) / 3
        assert r.training_goals == goals and goals > 0
        assert math.isclose(r.late_episode_length_s, length, rel_tol=1e-12)
    all_goals = sum(
        int(pd.read_csv(root / f"runs/dqn/seed{s}/episodes.csv")["goals_reached"].sum())
        for s in (0, 1, 2)
    )
    assert table.iloc[0].training_goals < all_goals / 3  # episodes 501-600 are not counted
    text = screen_markdown(table, *choose_stage(table))
    first = table.iloc[0]
    assert f"| {first.training_goals:.1f} | {first.late_episode_length_s:.1f} |" in text
    assert "training goals, episodes 1-500" in text
    assert math.isnan(table["heading_rule_success_rate"].iloc[0])  # no conditions sweep here
