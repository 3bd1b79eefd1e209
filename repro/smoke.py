"""``make smoke``: the whole pipeline, reduced, into a temporary directory, then checks.

Every method x 2 seeds x 30 episodes, checkpoints 10,20,30, 10 evaluation cases, 2 jobs;
then the figures and tables, and a check of every expected file and of the table schema.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from repro import schema
from repro.config import METHODS, make_run_config
from repro.report.tables import TABLE_IV_COLUMNS

SEEDS = [0, 1]
CHECKPOINTS = (10, 20, 30)
EVAL_EPISODES = 10
FIGURES = [
    "fig6_total_reward.png",
    "fig6_total_reward.pdf",
    "fig7_max_q.png",
    "fig7_max_q.pdf",
    "success_rate.png",
    "trajectories.png",
]


def check_outputs(root: Path, methods, seeds, checkpoints, eval_episodes) -> list[str]:
    """Problems found in a pipeline's outputs (empty list = all good)."""
    from repro.artifacts import verify_run

    problems = []
    for m in methods:
        for s in seeds:
            d = root / "data" / "runs" / m / f"seed{s}"
            try:
                verify_run(d)
            except Exception as e:
                problems.append(str(e))
                continue
            ep = pd.read_csv(d / "episodes.csv")
            if list(ep.columns) != list(schema.EPISODE_COLUMNS) or len(ep) != max(checkpoints):
                problems.append(f"{d}/episodes.csv: bad columns or {len(ep)} rows")
            for c in checkpoints:
                ev = pd.read_csv(d / f"eval_{c}.csv")
                if len(ev) != eval_episodes:
                    problems.append(f"{d}/eval_{c}.csv: {len(ev)} rows != {eval_episodes}")
    for name in FIGURES:
        f = root / "figures" / name
        if not f.exists() or f.stat().st_size < 1000:
            problems.append(f"missing or empty figure {f}")
    table = root / "paper_tables" / "table_iv.csv"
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
    if not (root / "paper_tables" / "table_iv.md").exists():
        problems.append("missing table_iv.md")
    return problems


def run_smoke(keep_dir: str | None = None, jobs: int = 2) -> int:
    from repro.grid import run_grid, write_spec
    from repro.report import make_all

    methods = list(METHODS)
    configs = [
        make_run_config(
            m,
            episodes=CHECKPOINTS[-1],
            checkpoints=CHECKPOINTS,
            eval_episodes=EVAL_EPISODES,
            snapshot_every=10,
        )
        for m in methods
    ]
    with tempfile.TemporaryDirectory(prefix="repro-smoke-") as tmp:
        root = Path(keep_dir) if keep_dir else Path(tmp)
        start = time.perf_counter()
        write_spec(root / "data", configs, SEEDS)
        failures = run_grid(configs, SEEDS, root / "data" / "runs", jobs=jobs, progress=False)
        if failures:
            print("smoke: training failed:\n  " + "\n  ".join(failures), file=sys.stderr)
            return 1
        make_all(root / "data", root / "figures", root / "paper_tables")
        problems = check_outputs(root, methods, SEEDS, CHECKPOINTS, EVAL_EPISODES)
        elapsed = time.perf_counter() - start
        for p in problems:
            print(f"smoke: {p}", file=sys.stderr)
        n = len(methods) * len(SEEDS)
        print(
            f"smoke: {n} runs, {0 if problems else n} checked OK, "
            f"{len(problems)} problem(s), {elapsed:.0f} s"
        )
        return 1 if problems else 0
