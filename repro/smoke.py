"""``make smoke``: the whole pipeline, reduced, into a temporary directory, then checks.

3 methods x 2 seeds x 30 episodes, checkpoints 10,20,30, 10 evaluation cases, 2 jobs;
then the figures and tables, and a check of every expected file and of the table schema.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from repro.config import METHODS
from repro.report.tables import TABLE_IV_COLUMNS

SMOKE = {"seeds": "0-1", "checkpoints": "10,20,30", "eval_episodes": "10", "jobs": "2"}
TABLE_COLUMNS = TABLE_IV_COLUMNS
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
    from repro.train import EPISODE_COLUMNS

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
            if list(ep.columns) != EPISODE_COLUMNS or len(ep) != max(checkpoints):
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
        if list(t.columns) != TABLE_COLUMNS:
            problems.append(f"{table}: columns {list(t.columns)} != {TABLE_COLUMNS}")
        if len(t) != len(methods) * len(checkpoints):
            problems.append(f"{table}: {len(t)} rows, expected {len(methods) * len(checkpoints)}")
        if not t["success_rate"].between(0, 1).all():
            problems.append(f"{table}: success rates outside [0, 1]")
    if not (root / "paper_tables" / "table_iv.md").exists():
        problems.append("missing table_iv.md")
    return problems


def run_smoke(keep_dir: str | None = None) -> int:
    from repro.__main__ import main

    with tempfile.TemporaryDirectory(prefix="repro-smoke-") as tmp:
        root = Path(keep_dir) if keep_dir else Path(tmp)
        data = root / "data"
        start = time.perf_counter()
        rc = main(
            [
                "reproduce",
                "--methods",
                ",".join(METHODS),
                "--seeds",
                SMOKE["seeds"],
                "--checkpoints",
                SMOKE["checkpoints"],
                "--eval-episodes",
                SMOKE["eval_episodes"],
                "--jobs",
                SMOKE["jobs"],
                "--data",
                str(data),
                "--snapshot-every",
                "10",
                "--no-progress",
            ]
        )
        if rc != 0:
            print("smoke: training failed", file=sys.stderr)
            return 1
        main(
            [
                "figures",
                "--data",
                str(data),
                "--figures",
                str(root / "figures"),
                "--tables",
                str(root / "paper_tables"),
            ]
        )
        problems = check_outputs(root, list(METHODS), [0, 1], [10, 20, 30], 10)
        elapsed = time.perf_counter() - start
        for p in problems:
            print(f"smoke: {p}", file=sys.stderr)
        n = len(METHODS) * 2
        print(
            f"smoke: {n} runs, {0 if problems else n} checked OK, "
            f"{len(problems)} problem(s), {elapsed:.0f} s"
        )
        return 1 if problems else 0
