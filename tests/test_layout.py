"""repro.layout: the names of data/ and their inverses, one discovery of the grids."""

import subprocess
import sys
from pathlib import Path

import pytest

import repro
from repro import layout
from repro.conditions import run_sources


@pytest.mark.parametrize(
    "profile, stage, name, where",
    [
        ("ideal", 1, "ideal", ""),
        ("ideal", 3, "ideal_stage3", "ideal_stage3"),
        ("ros_gazebo", 1, "ros_gazebo", "ros_gazebo"),
        ("ros_gazebo", 2, "ros_gazebo_stage2", "ros_gazebo_stage2"),
    ],
)
def test_regime_names_and_directories_round_trip(tmp_path, profile, stage, name, where):
    assert layout.regime_name(profile, stage) == name
    assert layout.parse_regime(name) == (profile, stage)
    assert layout.regime_dir(tmp_path, profile, stage) == tmp_path / where


@pytest.mark.parametrize("name", ["runs", "ideal_stage1", "ros_gazebo_C0.1", "robotis_screen"])
def test_other_names_are_no_regime(name):
    assert layout.parse_regime(name) is None


def test_checkpoint_files_parse_back():
    names = layout.checkpoint_files([500, 1000])
    assert names[:3] == ["checkpoint_500.pt", "eval_500.csv", "paths_500.csv"]
    assert [layout.parse_checkpoint_file(n) for n in names[3:]] == [
        ("checkpoint", 1000),
        ("eval", 1000),
        ("paths", 1000),
    ]
    for other in ("eval_500.pt", "checkpoint_x.pt", "episodes.csv"):
        assert layout.parse_checkpoint_file(other) is None
    assert layout.parse_seed_dir("seed0") == 0 and layout.parse_seed_dir("seedx") is None


def _grid(path, finished=True):
    run = layout.run_dir(path / layout.RUNS, "dqn", 0)
    run.mkdir(parents=True)
    (run / layout.CONFIG).write_text("{}")
    if finished:
        (run / layout.MANIFEST).write_text("{}")


def test_one_discovery_serves_the_report_the_sweep_and_status(tmp_path):
    for d in (
        tmp_path,
        tmp_path / "ros_gazebo",
        layout.screen_dir(tmp_path, 2),
        layout.robotis_screen_dir(tmp_path),
        layout.checkpoint_curve_dir(tmp_path, "dqn"),
        layout.skip_sweep_dir(tmp_path / "ros_gazebo") / "skip2",
    ):
        _grid(d)
    # A condition's evaluations have a runs/ source too: never a grid.
    _grid(layout.condition_dir(tmp_path, "ideal"))
    found = {g.path.relative_to(tmp_path).as_posix(): g.kind for g in layout.grids(tmp_path)}
    assert found == {
        ".": layout.MAIN,
        "supplementary/dqn_checkpoints": layout.CHECKPOINT_CURVE,
        "ros_gazebo": layout.REGIME,
        "ros_gazebo/supplementary/skip_sweep/skip2": layout.SKIP_SWEEP_GRID,
        "screen/ros_gazebo_stage2": layout.SCREEN_GRID,
        "robotis_screen": layout.SCREEN_GRID,
    }
    # The sweep evaluates the main grid, the regimes and the ROBOTIS screen, nothing else.
    assert list(run_sources(tmp_path)) == ["runs", "robotis_screen", "ros_gazebo"]
    regime = layout.grid_at(tmp_path / "ros_gazebo")
    assert (regime.condition, regime.conditions_root, regime.source) == (
        "ros_gazebo",
        tmp_path,
        "ros_gazebo",
    )
    main = layout.grid_at(tmp_path)
    assert (main.condition, main.conditions_root, main.source) == ("ideal", tmp_path, "runs")


def test_the_report_imports_neither_torch_nor_mujoco():
    code = (
        "import pkgutil, importlib, sys, repro.report as r\n"
        "for m in pkgutil.walk_packages(r.__path__, 'repro.report.'):\n"
        "    importlib.import_module(m.name)\n"
        "heavy = sorted(n for n in ('torch', 'mujoco', 'dm_control') if n in sys.modules)\n"
        "print(','.join(heavy))\n"
    )
    root = Path(repro.__file__).resolve().parents[1]  # this checkout's package, not another
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root
    )
    assert out.stdout.strip() == "", f"repro.report imports {out.stdout.strip()}"
