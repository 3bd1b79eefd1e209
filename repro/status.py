"""Where a long grid stands: ``python -m repro status [--data data]``.

For every grid under the data directory (``runs/`` and each ``<regime>/runs``, the screen's
and the supplementary ones), one line per method: runs finished, failed and started, the
episodes done (as of each run's last snapshot or its end), its wall time so far and an
estimate of the time left. Reads only the run directories' small files (``grid.json``,
``config.json``, ``manifest.json``, ``failed.json``, ``timing.csv``); writes nothing, so it
is safe beside a running grid.

The estimate: per started run, the episodes left times its seconds per episode over its last
``RATE_WINDOW`` logged episodes; per method, the slowest run (a lockstep group ends with its
slowest seed). Methods not started yet have none, and groups that wait for a free worker
are not counted, so it is a lower bound for the whole grid.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from repro import layout
from repro.artifacts import MANIFEST, CorruptFileError, read_manifest

RATE_WINDOW = 100


@dataclass
class MethodStatus:
    method: str
    expected: int  # runs the grid expects (its grid.json), else those on disk
    finished: int
    failed: int
    started: int
    episodes_low: int
    episodes_high: int
    episodes_total: int | None
    wall_s: float  # the longest run's wall time so far
    left_s: float  # NaN when no started run gives a rate
    corrupt: int = 0  # runs whose manifest is unreadable, changed or of the wrong shape


def _manifest_state(run: Path) -> str | None:
    """'finished', 'corrupt' (a manifest that ``read_manifest`` refuses) or None (none)."""
    try:
        return None if read_manifest(run) is None else "finished"
    except CorruptFileError:
        return "corrupt"


def _timing(run: Path) -> list[tuple[int, float]]:
    path = run / layout.TIMING
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines()[1:]:
        try:
            episode, wall = line.split(",")[:2]
            rows.append((int(episode), float(wall)))
        except ValueError:
            continue  # a line cut by a writer in progress: skip it
    return rows


def _episodes(run: Path) -> int | None:
    try:
        return int(json.loads((run / layout.CONFIG).read_text())["episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def grid_status(grid: Path) -> list[MethodStatus]:
    """``grid`` holds ``runs/<method>/seed<k>/`` and, from ``repro reproduce``, grid.json."""
    spec = {}
    if (grid / layout.GRID_SPEC).exists():
        try:
            spec = json.loads((grid / layout.GRID_SPEC).read_text())
        except (OSError, ValueError):
            spec = {}
    methods = list(spec.get("methods") or [])
    methods += sorted(
        p.name for p in (grid / layout.RUNS).iterdir() if p.is_dir() and p.name not in methods
    )
    out = []
    for method in methods:
        runs = sorted(
            p for p in (grid / "runs" / method).glob("seed*") if p.is_dir() and p.name[4:].isdigit()
        )
        states = {r: _manifest_state(r) for r in runs}
        finished = [r for r in runs if states[r] == "finished"]
        corrupt = [r for r in runs if states[r] == "corrupt"]
        failed = [r for r in runs if (r / "failed.json").exists()]
        done, walls, left = [], [], []
        total = spec.get("episodes")
        for r in runs:
            timing = _timing(r)
            n_total = _episodes(r) or total
            n = timing[-1][0] if timing else 0
            done.append(n)
            walls.append(timing[-1][1] if timing else 0.0)
            if r in finished or r in corrupt or r in failed or not n_total:
                continue
            recent = [t for t in timing if t[0] >= n - RATE_WINDOW] if timing else []
            if len(recent) >= 2 and recent[-1][0] > recent[0][0]:
                rate = (recent[-1][1] - recent[0][1]) / (recent[-1][0] - recent[0][0])
                left.append((n_total - n) * rate)
        seeds = (spec.get("method_seeds") or {}).get(method, spec.get("seeds"))
        expected = len(seeds or []) or len(runs)
        unfinished = expected - len(finished) - len(failed)
        out.append(
            MethodStatus(
                method=method,
                expected=expected,
                finished=len(finished),
                failed=len(failed),
                started=len(runs),
                episodes_low=min(done) if done else 0,
                episodes_high=max(done) if done else 0,
                episodes_total=int(total) if total else None,
                wall_s=max(walls) if walls else 0.0,
                left_s=0.0 if unfinished == 0 else (max(left) if left else math.nan),
                corrupt=len(corrupt),
            )
        )
    return out


def grids(data: Path) -> list[Path]:
    """Every grid under ``data`` (``layout.grids``) with a started run, by path (``data``
    itself first)."""
    found = sorted(g.path for g in layout.grids(data))
    return [g for g in found if any(g.joinpath(layout.RUNS).glob(f"*/seed*/{layout.CONFIG}"))]


def _hours(s: float) -> str:
    if not math.isfinite(s):
        return "-"
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min"


def versions_line(grid: Path) -> str | None:
    """What made the grid's finished runs: their numerics version (what identifies a result:
    ``repro.numerics``; 'current' when it is this code's) and, as provenance, their source
    hashes and CPUs; None before any run finished."""
    from collections import Counter

    from repro import numerics

    made = Counter()
    for path in sorted(grid.glob(f"runs/*/seed*/{MANIFEST}")):
        try:
            v = json.loads(path.read_text()).get("versions", {})
            made[(numerics.describe(v), v.get("repro_code", "?"), _cpu(v))] += 1
        except (OSError, ValueError, AttributeError):
            made[("unreadable manifest", "?", "?")] += 1
    if not made:
        return None
    current = f"numerics {numerics.NUMERICS}"
    parts = [
        f"{n} run(s) of {what}{' (current)' if what == current else ' (stale)'}, code {code}"
        + (f", {cpu}" if cpu else "")
        for (what, code, cpu), n in sorted(made.items())
    ]
    return "  made by: " + "; ".join(parts)


def _cpu(versions: dict) -> str:
    """The CPU part of a manifest's platform key (manifests before it record none)."""
    fields = dict(
        f.split("=", 1) for f in str(versions.get("platform", "")).split(" | ") if "=" in f
    )
    return " ".join(fields[k] for k in ("cpu_vendor", "cpu_capability") if k in fields)


def status_text(data: Path) -> str:
    lines = []
    for grid in grids(data):
        rows = grid_status(grid)
        lines.append(f"{grid}:")
        if made := versions_line(grid):
            lines.append(made)
        lines += [
            f"  {'method':<14} {'finished':>8} {'failed':>6} {'episodes':>13} "
            f"{'wall so far':>11} {'left (est.)':>11}",
        ]
        for s in rows:
            span = (
                f"{s.episodes_low}"
                if s.episodes_low == s.episodes_high
                else f"{s.episodes_low}-{s.episodes_high}"
            )
            of = f"/{s.episodes_total}" if s.episodes_total else ""
            done = s.finished + s.failed >= s.expected
            left = "done" if done else "not started" if s.started == 0 else _hours(s.left_s)
            if s.corrupt:  # never "done": those runs are not finished until repaired
                left = f"{s.corrupt} corrupt"
            lines.append(
                f"  {s.method:<14} {f'{s.finished}/{s.expected}':>8} {s.failed:>6} "
                f"{span + of:>13} {_hours(s.wall_s):>11} {left:>11}"
            )
    if not lines:
        return f"{data}: no runs"
    lines.append(
        "episodes: as of each run's last snapshot (every 100 episodes); left: the slowest "
        "started run of each method at its recent pace (queued groups not counted)"
    )
    return "\n".join(lines)
