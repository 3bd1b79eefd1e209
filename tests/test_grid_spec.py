"""grid.json: a grid trained in parts is one spec, each method with its own seeds, and a
call for a subset never rewrites it with less."""

import json
import shutil
from pathlib import Path

import pytest

from repro.__main__ import main
from repro.config import make_run_config
from repro.grid import write_spec
from repro.status import grid_status

ROOT = Path(__file__).resolve().parents[1]


def configs(*methods):
    return [make_run_config(m, episodes=30, checkpoints=(10, 30)) for m in methods]


def test_the_paper_methods_with_ten_seeds_and_the_ablations_with_five_make_one_spec(tmp_path):
    write_spec(tmp_path, configs("dqn", "dqn_gru", "dqn_gru_skip"), list(range(10)))
    write_spec(tmp_path, configs("dqn_nodrop", "dqn_stack", "dqn_skip"), list(range(5)))
    spec = json.loads((tmp_path / "grid.json").read_text())
    assert spec["methods"] == [
        "dqn",
        "dqn_gru",
        "dqn_gru_skip",
        "dqn_nodrop",
        "dqn_stack",
        "dqn_skip",
    ]
    assert spec["method_seeds"]["dqn"] == list(range(10))
    assert spec["method_seeds"]["dqn_skip"] == list(range(5))
    before = (tmp_path / "grid.json").read_bytes()
    write_spec(tmp_path, configs("dqn"), [0])  # a subset: nothing is lost
    assert (tmp_path / "grid.json").read_bytes() == before
    (tmp_path / "runs" / "dqn_skip" / "seed0").mkdir(parents=True)
    status = {s.method: s.expected for s in grid_status(tmp_path)}
    assert status["dqn"] == 10 and status["dqn_skip"] == 5
    write_spec(tmp_path, [make_run_config("dqn", episodes=40, checkpoints=(40,))], [0])
    assert json.loads((tmp_path / "grid.json").read_text())["methods"] == ["dqn"]  # a new grid


def test_the_report_expects_each_methods_own_seeds(tmp_path):
    from repro.report.data import load

    write_spec(tmp_path, configs("dqn"), [0, 1])
    write_spec(tmp_path, configs("dqn_skip"), [0])
    (tmp_path / "runs").mkdir()
    missing = sorted(w for w in load(tmp_path).warnings if w.startswith("missing run"))
    assert missing == [
        "missing run: runs/dqn/seed0 (not drawn)",
        "missing run: runs/dqn/seed1 (not drawn)",
        "missing run: runs/dqn_skip/seed0 (not drawn)",
    ]


@pytest.mark.skipif(not (ROOT / "data" / "ros_gazebo" / "grid.json").exists(), reason="no grid")
def test_reproduce_on_a_finished_grid_says_so_and_keeps_its_spec(tmp_path, capsys):
    data = tmp_path / "ros_gazebo"
    shutil.copytree(ROOT / "data" / "ros_gazebo", data)
    before = (data / "grid.json").read_bytes()
    for methods in ("dqn,dqn_gru,dqn_gru_skip", "dqn"):
        argv = ["reproduce", "--methods", methods, "--num-seeds", "5", "--data", str(data)]
        argv += ["--checkpoints", "500,1000,3000", "--profile", "ros_gazebo", "--update", "auto"]
        assert main(argv) == 0
        n = 5 * len(methods.split(","))
        assert f"{n} of {n} runs already finished" in capsys.readouterr().out
        assert (data / "grid.json").read_bytes() == before
