"""What training episodes end in (``training_outcomes.md``): counted by hand on synthetic runs."""

import numpy as np
import pandas as pd
import pytest

from repro.report import stats
from repro.report.data import Dataset, Run
from repro.report.training import outcomes_markdown, outcomes_table, per_seed_outcomes

SEEDS = (0, 1, 2)


def _dataset(tmp_path):
    """Episodes 1-400. dqn: every third episode (e % 3 == 0) collides after 10 s with no goal,
    the others run 50 s and reach 2 + seed goals. dqn_gru: every episode 50 s, 4 goals."""
    e = np.arange(1, 401)
    runs = {}
    for s in SEEDS:
        crash = e % 3 == 0
        dqn = pd.DataFrame(
            {
                "episode": e,
                "sim_time_s": np.where(crash, 10.0, 50.0),
                "goals_reached": np.where(crash, 0, 2 + s),
                "collided": crash.astype(int),
            }
        )
        gru = pd.DataFrame({"episode": e, "sim_time_s": 50.0, "goals_reached": 4, "collided": 0})
        runs[("dqn", s)] = Run("dqn", s, tmp_path, True, dqn)
        runs[("dqn_gru", s)] = Run("dqn_gru", s, tmp_path, True, gru)
    return Dataset(tmp_path, runs, ["dqn", "dqn_gru"], list(SEEDS), [], 400, [])


def test_measures_equal_hand_counts_over_episodes_from_300(tmp_path):
    ds = _dataset(tmp_path)
    per_seed = per_seed_outcomes(ds)
    # episodes 300..400: 101 of them; e % 3 == 0 at 300, 303, ..., 399: 34 collisions
    late, crashes = 101, 34
    for s in SEEDS:
        row = per_seed[(per_seed["method"] == "dqn") & (per_seed["seed"] == s)].iloc[0]
        assert row["episodes"] == late
        assert row["collision_fraction"] == pytest.approx(crashes / late, rel=1e-12)
        goals = (late - crashes) * (2 + s)
        seconds = crashes * 10.0 + (late - crashes) * 50.0
        assert row["goals_per_episode"] == pytest.approx(goals / late, rel=1e-12)
        assert row["goals_per_minute"] == pytest.approx(60 * goals / seconds, rel=1e-12)
        assert row["episode_length_s"] == pytest.approx(seconds / late, rel=1e-12)

    table = outcomes_table(ds, per_seed)
    assert list(table["method"]) == ["dqn", "dqn_gru"]
    dqn, gru = table.iloc[0], table.iloc[1]
    per_goal = [(late - crashes) * (2 + s) / late for s in SEEDS]
    assert dqn["goals_per_episode"] == pytest.approx(np.mean(per_goal), rel=1e-12)
    low, high = stats.t_interval(per_goal)  # the report's interval over seeds
    assert (dqn["goals_per_episode_ci_low"], dqn["goals_per_episode_ci_high"]) == (low, high)
    assert low < np.mean(per_goal) < high
    # identical seeds: the CI collapses onto the value
    assert gru["goals_per_minute"] == pytest.approx(4.8)
    assert gru["goals_per_minute_ci_low"] == gru["goals_per_minute_ci_high"] == pytest.approx(4.8)
    assert gru["collision_fraction"] == 0.0 and gru["episode_length_s"] == 50.0

    text = outcomes_markdown(ds, table)
    assert "| DQN + GRU | 3 | 4.00 (every seed) | 4.80 (every seed) | 0.0% (every seed) |" in text
    assert f"| DQN alone | 3 | {np.mean(per_goal):.2f} [{low:.2f}, {high:.2f}] |" in text


def test_runs_without_late_episodes_are_left_out(tmp_path):
    e = np.arange(1, 200)  # never reaches episode 300
    early = pd.DataFrame({"episode": e, "sim_time_s": 5.0, "goals_reached": 0, "collided": 1})
    ds = Dataset(
        tmp_path, {("dqn", 0): Run("dqn", 0, tmp_path, False, early)}, ["dqn"], [0], [], 199, []
    )
    assert per_seed_outcomes(ds).empty
    assert outcomes_table(ds, per_seed_outcomes(ds)).empty


def test_an_unfinished_run_counts_with_its_episodes_so_far_and_is_said(tmp_path):
    e = np.arange(1, 351)
    ep = pd.DataFrame({"episode": e, "sim_time_s": 50.0, "goals_reached": 3, "collided": 0})
    runs = {("dqn", s): Run("dqn", s, tmp_path, s != 1, ep) for s in SEEDS}
    ds = Dataset(tmp_path, runs, ["dqn"], list(SEEDS), [], 400, [])
    table = outcomes_table(ds, per_seed_outcomes(ds))
    assert table.iloc[0]["seeds"] == 3 and table.iloc[0]["unfinished"] == 1
    text = outcomes_markdown(ds, table)
    assert "| DQN alone | 3 (1 unfinished) | 3.00 (every seed) |" in text
    assert "An unfinished run counts with the episodes it has so far." in text
