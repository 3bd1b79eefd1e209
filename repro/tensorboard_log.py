"""TensorBoard scalars of training runs: written live while they train, or from their logs.

``LiveScalars`` is what ``train(..., tensorboard=DIR)`` writes as each episode ends: every
column of episodes.csv (tag ``train/<column>``: total reward, mean max-Q, goals, collision,
epsilon, loss, ...) and, at each checkpoint, the evaluation's Table IV numbers (tag
``eval/<name>``), one event file per run under ``DIR/<method>/seed<k>``, step = episode.
Logging reads what training computed and changes nothing it computes. ``export_run`` writes
the same ``train/`` scalars for a run that finished earlier, from its episodes.csv.
Needs the optional ``tensorboard`` package (``pip install tensorboard``).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

from repro import layout


def check_available() -> None:
    """Raises RuntimeError with an install hint when tensorboard cannot be imported."""
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError as e:
        raise RuntimeError(
            f"--tensorboard needs the optional tensorboard package ({e}): pip install tensorboard"
        ) from None


def run_log_dir(log_dir, run_dir) -> Path:
    """Where one run's event file goes: ``<log_dir>/<method>/seed<k>``, as its run dir."""
    run_dir = Path(run_dir)
    return Path(log_dir) / run_dir.parent.name / run_dir.name


def _add(writer, tag: str, value, step: int, walltime=None) -> None:
    value = float(value)
    if math.isfinite(value):  # NaN (no update yet, no success) is no point
        writer.add_scalar(tag, value, step, walltime=walltime)


class LiveScalars:
    """One SummaryWriter per run dir; flushed at each episode so a running TensorBoard sees it."""

    def __init__(self, log_dir, run_dirs) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self._writers = {
            Path(d): SummaryWriter(log_dir=str(run_log_dir(log_dir, d))) for d in run_dirs
        }

    def episode(self, run_dir, row: dict) -> None:
        writer = self._writers[Path(run_dir)]
        step = int(row["episode"])
        for column, value in row.items():
            if column != "episode":
                _add(writer, f"train/{column}", value, step)
        writer.flush()

    def evaluation(self, run_dir, episode: int, summary: dict) -> None:
        writer = self._writers[Path(run_dir)]
        for name, value in summary.items():
            _add(writer, f"eval/{name}", value, episode)
        writer.flush()

    def close(self) -> None:
        for writer in self._writers.values():
            writer.close()


def _read(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def export_run(run_dir, log_dir) -> Path:
    """Writes the per-episode scalars of one finished run from its logs; returns the directory."""
    from torch.utils.tensorboard import SummaryWriter

    run_dir = Path(run_dir)
    target = run_log_dir(log_dir, run_dir)
    rows = _read(run_dir / layout.EPISODES)
    wall = {int(r["episode"]): float(r["wall_s"]) for r in _read(run_dir / layout.TIMING)}
    start = (run_dir / layout.EPISODES).stat().st_mtime - max(wall.values(), default=0.0)
    writer = SummaryWriter(log_dir=str(target))
    try:
        for row in rows:
            episode = int(row["episode"])
            walltime = start + wall.get(episode, 0.0) if wall else time.time()
            for column, text in row.items():
                if column != "episode" and text not in ("", None):
                    _add(writer, f"train/{column}", text, episode, walltime)
    finally:
        writer.close()
    return target
