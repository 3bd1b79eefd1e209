"""`repro status`: counts and the time-left estimate against hand computation."""

import json
import math

import pytest

from repro.__main__ import main
from repro.status import grid_status, grids, status_text


def _run(root, method, seed, timing, episodes=1000, finished=False, failed=False):
    d = root / "runs" / method / f"seed{seed}"
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"method": method, "episodes": episodes}))
    (d / "timing.csv").write_text("episode,wall_s\n" + "".join(f"{e},{w}\n" for e, w in timing))
    if finished:  # a manifest status can read (one it cannot is "corrupt", never done)
        (d / "manifest.json").write_text(json.dumps({"format": 1, "files": {}}))
    if failed:
        (d / "failed.json").write_text("{}")


@pytest.fixture
def data(tmp_path):
    g = tmp_path / "ros_gazebo"
    g.mkdir()
    (g / "grid.json").write_text(
        json.dumps({"methods": ["dqn", "dqn_gru"], "seeds": [0, 1], "episodes": 1000})
    )
    # dqn_gru seed 0: 2 s/episode over its last 100; seed 1: 3 s/episode, 200 episodes done
    _run(g, "dqn_gru", 0, [(100, 150.0), (200, 350.0), (300, 550.0)])
    _run(g, "dqn_gru", 1, [(100, 250.0), (200, 550.0)])
    _run(tmp_path, "dqn", 0, [(1000, 900.0)], finished=True)
    _run(tmp_path, "dqn", 1, [(400, 500.0)], failed=True)
    # a conditions sweep's evaluations are not a grid
    (tmp_path / "conditions" / "ideal" / "runs" / "dqn" / "seed0").mkdir(parents=True)
    return tmp_path


def test_counts_and_the_slowest_run_decides(data):
    by = {s.method: s for s in grid_status(data / "ros_gazebo")}
    gru = by["dqn_gru"]
    assert (gru.finished, gru.failed, gru.started, gru.expected) == (0, 0, 2, 2)
    assert (gru.episodes_low, gru.episodes_high, gru.episodes_total) == (200, 300, 1000)
    assert gru.wall_s == 550.0
    # seed 0: 700 left x 2 s = 1400 s; seed 1: 800 left x 3 s = 2400 s
    assert gru.left_s == pytest.approx(2400.0)
    assert by["dqn"].started == 0 and math.isnan(by["dqn"].left_s)


def test_finished_and_failed_runs_leave_nothing_to_wait_for(data):
    (dqn,) = grid_status(data)
    assert (dqn.finished, dqn.failed, dqn.left_s) == (1, 1, 0.0)


def test_grids_skip_the_conditions_sweep_and_list_the_data_dir_first(data):
    assert grids(data) == [data, data / "ros_gazebo"]
    text = status_text(data)
    assert "dqn_gru" in text and "40 min" in text and "not started" in text and "done" in text


def test_the_command(data, capsys):
    assert main(["status", "--data", str(data)]) == 0
    assert str(data / "ros_gazebo") in capsys.readouterr().out
