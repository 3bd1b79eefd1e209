"""``make smoke``: the whole pipeline, reduced, into a temporary directory, then checks.

Every method (the paper's and the ablations) x 2 seeds x 30 episodes, checkpoints 10,20,30, 10
evaluation cases, 2 jobs; the ROS-Gazebo regime (one method, one seed, 10 episodes, into
data/ros_gazebo/); a conditions sweep of three conditions with 3 cases; then the figures and
tables, and a check of every expected file and of the table schema.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from repro import layout, schema
from repro.config import METHODS, make_run_config
from repro.report.tables import TABLE_IV_COLUMNS

SEEDS = [0, 1]
CHECKPOINTS = (10, 20, 30)
EVAL_EPISODES = 10
# The ROS-Gazebo regime (make reproduce PROFILE=ros_gazebo) and the conditions sweep, reduced.
REGIME = "ros_gazebo"
REGIME_METHODS = ["dqn_gru_skip"]
REGIME_CHECKPOINTS = (5, 10)
SWEEP_CONDITIONS = ["ideal", "ros_gazebo", "ideal_random_start"]
SWEEP_CASES = 3
FIGURES = [
    f"{name}.{fmt}"
    for name in ("fig6_total_reward", "fig7_max_q", "success_rate", "trajectories")
    for fmt in ("png", "pdf")
]


def check_outputs(
    root: Path, methods, seeds, checkpoints, eval_episodes, data=None, figures=None, tables=None
) -> list[str]:
    """Problems found in a pipeline's outputs (empty list = all good)."""
    from repro.artifacts import verify_run

    data = root / "data" if data is None else data
    figures = root / "figures" if figures is None else figures
    tables = root / "paper_tables" if tables is None else tables
    problems = []
    for m in methods:
        for s in seeds:
            d = layout.run_dir(data / layout.RUNS, m, s)
            try:
                verify_run(d)
            except Exception as e:
                problems.append(str(e))
                continue
            ep = pd.read_csv(d / layout.EPISODES)
            if list(ep.columns) != list(schema.EPISODE_COLUMNS) or len(ep) != max(checkpoints):
                problems.append(f"{d}/episodes.csv: bad columns or {len(ep)} rows")
            for c in checkpoints:
                ev = pd.read_csv(layout.eval_path(d, c))
                if len(ev) != eval_episodes:
                    problems.append(f"{d}/eval_{c}.csv: {len(ev)} rows != {eval_episodes}")
    for name in FIGURES:
        f = figures / name
        if not f.exists() or f.stat().st_size < 1000:
            problems.append(f"missing or empty figure {f}")
    table = tables / "table_iv.csv"
    if not table.exists():
        problems.append(f"missing {table}")
    else:
        t = pd.read_csv(table)
        if list(t.columns) != TABLE_IV_COLUMNS:
            problems.append(f"{table}: columns {list(t.columns)} != {TABLE_IV_COLUMNS}")
        if len(t) != len(methods) * len(checkpoints):
            problems.append(f"{table}: {len(t)} rows, expected {len(methods) * len(checkpoints)}")
        if not t["success_rate"].between(0, 1).all():
            problems.append(f"{table}: success rates outside [0, 1]")
    if not (tables / "table_iv.md").exists():
        problems.append(f"missing {tables / 'table_iv.md'}")
    return problems


def check_conditions(root: Path) -> list[str]:
    problems = []
    table = root / "paper_tables" / "conditions.csv"
    if not table.exists():
        return [f"missing {table}"]
    t = pd.read_csv(table)
    if sorted(t["condition"].unique()) != sorted(SWEEP_CONDITIONS):
        problems.append(f"{table}: conditions {sorted(t['condition'].unique())}")
    if not {"heading_rule", "heading_rule_skip10", f"{REGIME}/{REGIME_METHODS[0]}"} <= set(
        t["method"]
    ):
        problems.append(f"{table}: methods {sorted(t['method'].unique())}")
    if not (root / "figures" / "conditions.png").exists():
        problems.append("missing figures/conditions.png")
    return problems


def check_short_answer(path: Path) -> list[str]:
    """Both regimes side by side, the heading rule's row included."""

    if not path.exists():
        return [f"missing {path}"]
    text = path.read_text()
    header = f"| {layout.regime_title('ideal')} | {layout.regime_title(REGIME)} |"
    missing = [w for w in (header, "| C1 |", "heading rule (not learned)") if w not in text]
    return [f"{path}: no {w!r}" for w in missing]


def run_smoke(keep_dir: str | None = None, jobs: int = 2) -> int:
    from repro.conditions import run_sweep
    from repro.grid import run_grid, write_spec
    from repro.report import make_all

    methods = list(METHODS)

    def configs(names, checkpoints, **task):
        return [
            make_run_config(
                m,
                episodes=checkpoints[-1],
                checkpoints=checkpoints,
                eval_episodes=EVAL_EPISODES,
                snapshot_every=5,
                **({"task": task} if task else {}),
            )
            for m in names
        ]

    with tempfile.TemporaryDirectory(prefix="repro-smoke-") as tmp:
        root = Path(keep_dir) if keep_dir else Path(tmp)
        data = root / "data"
        start = time.perf_counter()

        def stage(what: str) -> None:  # flushed: a log or CI shows where the minutes go
            print(f"smoke: {what} ({time.perf_counter() - start:.0f} s)", flush=True)

        failures = []
        for directory, grid, seeds in (
            (data, configs(methods, CHECKPOINTS), SEEDS),
            (data / REGIME, configs(REGIME_METHODS, REGIME_CHECKPOINTS, profile=REGIME), [0]),
        ):
            stage(f"training {len(grid)} method(s) x {len(seeds)} seed(s) into {directory}")
            write_spec(directory, grid, seeds)
            failures += run_grid(grid, seeds, directory / layout.RUNS, jobs=jobs, progress=False)
        if failures:
            print("smoke: training failed:\n  " + "\n  ".join(failures), file=sys.stderr)
            return 1
        stage(f"conditions sweep ({', '.join(SWEEP_CONDITIONS)})")
        run_sweep(data, SWEEP_CASES, jobs, progress=False, only=SWEEP_CONDITIONS)
        stage("figures and tables")
        make_all(data, root / "figures", root / "paper_tables")
        stage("checking every output")
        problems = check_outputs(root, methods, SEEDS, CHECKPOINTS, EVAL_EPISODES)
        problems += check_outputs(
            root,
            REGIME_METHODS,
            [0],
            REGIME_CHECKPOINTS,
            EVAL_EPISODES,
            data / REGIME,
            root / "figures" / REGIME,
            root / "paper_tables" / REGIME,
        )
        problems += check_conditions(root)
        problems += check_short_answer(root / "paper_tables" / "short_answer.md")
        if not (root / "figures" / "regimes.png").exists():
            problems.append("missing figures/regimes.png")
        elapsed = time.perf_counter() - start
        for p in problems:
            print(f"smoke: {p}", file=sys.stderr)
        n = len(methods) * len(SEEDS) + len(REGIME_METHODS)
        print(
            f"smoke: {n} runs (the {REGIME} regime included) and a conditions sweep, "
            f"{len(problems)} problem(s), {elapsed:.0f} s"
        )
        return 1 if problems else 0
