"""Which goals the agents reach against the heading rule's (``rule_goals.csv``/``.md``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_report import METHODS, make_data

from repro.artifacts import CorruptFileError
from repro.report import load, make_all
from repro.report.rule_goals import rule_eval_path, write

CASES = 20  # test_report.write_run's
LAST = 3000
RULE_SOLVES = [0, 1, 2, 10, 11]
DISTANCE = 0.5 + 0.1 * np.arange(CASES)  # case k's goal is 0.5 + 0.1 k m straight ahead


def _set_goals(csv: Path) -> None:
    ev = pd.read_csv(csv)
    ev["goal_x"], ev["goal_y"], ev["goal_distance_m"] = DISTANCE, 0.0, DISTANCE
    ev.to_csv(csv, index=False)


def _data(tmp_path: Path, rule_solves=RULE_SOLVES) -> Path:
    # Unfinished runs (no manifest), so that their evaluations can be given other goals.
    data = make_data(tmp_path / "data", unfinished=[(m, s) for m in METHODS for s in (0, 1, 2)])
    for f in data.glob(f"runs/*/seed*/eval_{LAST}.csv"):
        _set_goals(f)
    rule = rule_eval_path(data, "ideal")
    rule.parent.mkdir(parents=True)
    success = np.isin(np.arange(CASES), rule_solves).astype(int)
    pd.DataFrame(
        {
            "case": np.arange(CASES),
            "goal_x": DISTANCE,
            "goal_y": 0.0,
            "goal_distance_m": DISTANCE,
            "success": success,
            "collided": 1 - success,
            "time_to_goal_s": np.where(success == 1, 5.0, np.nan),
            "steps": 10,
        }
    ).to_csv(rule, index=False)
    return data


def test_each_methods_solved_cases_are_split_by_the_rules(tmp_path):
    data = _data(tmp_path)
    make_all(data, tmp_path / "figures", tmp_path / "tables")
    table = pd.read_csv(tmp_path / "tables" / "rule_goals.csv").set_index("method")
    assert list(table.index) == list(METHODS)
    # test_report.write_run: at the last checkpoint dqn's seed s solves cases 0 .. 7 - s.
    dqn = table.loc["dqn"]
    assert (dqn.checkpoint, dqn.seeds) == (LAST, 3)
    assert dqn.solved == pytest.approx(7.0)  # 8, 7, 6
    assert dqn.solved_of_rule_solved == pytest.approx(3.0)  # cases 0-2 on every seed
    assert dqn.solved_of_rule_failed == pytest.approx(4.0)  # 5, 4, 3
    assert dqn.share_of_rule_solved == pytest.approx(3 / 5)
    assert dqn.share_of_rule_failed == pytest.approx(4 / 15, abs=1e-6)  # the CSV keeps 6 decimals
    # Per seed, then over seeds: solved 0.85, 0.80, 0.75 m; failed 1.85, 1.80, 1.75 m.
    assert dqn.goal_distance_solved_m == pytest.approx(0.80)
    assert dqn.goal_distance_failed_m == pytest.approx(1.80)
    assert (dqn.solved_by_any_seed, dqn.solved_by_any_seed_of_rule_solved) == (8, 3)
    md = (tmp_path / "tables" / "rule_goals.md").read_text()
    assert "The heading rule solves 5 of them (cases 0, 1, 2, 10, 11)" in md
    assert "| DQN alone | 3 | 7.0 | 3.0 (60%) | 4.0 (27%) | 0.80 | 1.80 | 8 (3) |" in md


def test_nothing_is_written_where_the_rule_solves_every_case_or_was_not_evaluated(tmp_path):
    data = _data(tmp_path, rule_solves=range(CASES))
    ds = load(data)
    write(ds, data, "ideal", tmp_path / "tables")
    assert not (tmp_path / "tables").exists()
    rule_eval_path(data, "ideal").unlink()
    write(ds, data, "ideal", tmp_path / "tables")
    assert not (tmp_path / "tables").exists()


def test_other_goals_than_the_rules_are_refused(tmp_path):
    data = _data(tmp_path)
    f = data / "runs" / "dqn_gru" / "seed1" / f"eval_{LAST}.csv"
    ev = pd.read_csv(f)
    ev.loc[3, "goal_y"] = 0.5
    ev.to_csv(f, index=False)
    with pytest.raises(CorruptFileError, match="runs/dqn_gru/seed1/eval_3000.csv"):
        write(load(data), data, "ideal", tmp_path / "tables")


def test_a_sweep_of_other_cases_than_the_grids_is_a_warning_not_a_table(tmp_path, capsys):
    data = _data(tmp_path)
    rule = rule_eval_path(data, "ideal")
    pd.read_csv(rule).head(CASES // 2).to_csv(rule, index=False)  # --eval-episodes 10
    warnings = write(load(data), data, "ideal", tmp_path / "tables")
    assert len(warnings) == 1 and "10 cases" in warnings[0] and "20" in warnings[0]
    assert "--eval-episodes" in capsys.readouterr().err
    assert not (tmp_path / "tables").exists()
