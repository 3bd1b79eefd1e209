"""TensorBoard scalars of finished training runs, from their episodes.csv and timing.csv.

Written after training from the run's own logs (training itself is unchanged): one event
file per run under ``<log_dir>/<method>/seed<k>``, one point per episode for every column of
episodes.csv (tag ``train/<column>``), at the episode's wall-clock time from timing.csv.
Needs the optional ``tensorboard`` package (``pip install tensorboard``).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path


def check_available() -> None:
    """Raises RuntimeError with an install hint when tensorboard cannot be imported."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError as e:
        raise RuntimeError(
            f"--tensorboard needs the optional tensorboard package ({e}): pip install tensorboard"
        ) from None


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def export_run(run_dir, log_dir) -> Path:
    """Writes the per-episode scalars of one run; returns its event directory."""
    from torch.utils.tensorboard import SummaryWriter

    run_dir = Path(run_dir)
    target = Path(log_dir) / run_dir.parent.name / run_dir.name
    rows = _read(run_dir / "episodes.csv")
    wall = {int(r["episode"]): float(r["wall_s"]) for r in _read(run_dir / "timing.csv")}
    start = (run_dir / "episodes.csv").stat().st_mtime - max(wall.values(), default=0.0)
    writer = SummaryWriter(log_dir=str(target))
    try:
        for row in rows:
            episode = int(row["episode"])
            walltime = start + wall.get(episode, 0.0) if wall else time.time()
            for column, text in row.items():
                if column == "episode" or text in ("", None):
                    continue
                value = float(text)
                if math.isfinite(value):
                    writer.add_scalar(f"train/{column}", value, episode, walltime=walltime)
    finally:
        writer.close()
    return target
