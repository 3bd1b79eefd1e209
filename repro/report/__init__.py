"""Report: Fig. 6, Fig. 7, success rate, trajectories and Table IV from the grid's CSV files.

Reads CSV only (no torch, no simulator), so it runs wherever the data directory is.
``make_all`` raises ``repro.artifacts.CorruptFileError`` (one line, naming the file) when a
finished run's files do not match its manifest or a CSV is malformed.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from repro.artifacts import atomic_write_text
from repro.report import stats, sweep
from repro.report.claims import claims_markdown, claims_table
from repro.report.data import Dataset, load
from repro.report.figures import make_figures
from repro.report.tables import per_seed_eval, table_iv, table_iv_csv, table_iv_markdown

__all__ = ["Dataset", "load", "make_all", "stats"]


def make_all(data_dir, figures_dir, tables_dir) -> list[str]:
    """Write every figure (``figures_dir``) and Table IV as CSV and markdown (``tables_dir``),
    the claims, and the supplementary skip sweep and dense-checkpoint runs when ``data_dir``
    holds them (``supplementary/``).

    Everything is first written into temporary directories next to the outputs and only
    renamed into place once all of it succeeded, so a failure leaves the previous set whole.
    Returns the warnings (missing, unfinished or partial runs), which are also printed to
    stderr; whatever data is present is still drawn.
    """
    finals = [Path(figures_dir), Path(tables_dir)]
    staged = []
    try:
        for final in finals:
            final.parent.mkdir(parents=True, exist_ok=True)
            staged.append(Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.tmp-")))
        warnings = _make_all(data_dir, staged[0], staged[1])
        for tmp, final in zip(staged, finals, strict=True):
            for f in sorted(p for p in tmp.rglob("*") if p.is_file()):
                target = final / f.relative_to(tmp)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(f, target)
    finally:
        for tmp in staged:
            shutil.rmtree(tmp, ignore_errors=True)
    return warnings


def _make_all(data_dir, figures_dir, tables_dir) -> list[str]:
    ds = load(data_dir)
    warnings = list(ds.warnings)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    per_seed = per_seed_eval(ds)
    table = table_iv(ds, per_seed)
    tables_dir = Path(tables_dir)
    atomic_write_text(tables_dir / "table_iv.csv", table_iv_csv(table))
    atomic_write_text(tables_dir / "table_iv.md", table_iv_markdown(ds, table, per_seed, warnings))
    claims = claims_table(ds, per_seed)
    atomic_write_text(tables_dir / "claims.md", claims_markdown(claims))
    if sweep.has_sweep(data_dir):
        sweep_seeds, sweep_warnings = sweep.sweep_per_seed(ds)
        for w in sweep_warnings:
            print(f"warning: {w}", file=sys.stderr)
        warnings += sweep_warnings
        sweep_table = sweep.sweep_table(sweep_seeds)
        atomic_write_text(tables_dir / "skip_sweep.csv", sweep.sweep_csv(sweep_table))
        atomic_write_text(
            tables_dir / "skip_sweep.md", sweep.sweep_markdown(sweep_table, sweep_seeds)
        )
    make_figures(ds, table, per_seed, Path(figures_dir))
    # Supplementary re-runs with dense checkpoints (`make checkpoint-curve`): their own
    # Table IV and figures, one row per checkpoint.
    for sub in sorted((Path(data_dir) / "supplementary").glob("*_checkpoints")):
        if sub.is_dir():
            out = Path("supplementary") / sub.name
            sub_warnings = _make_all(sub, Path(figures_dir) / out, tables_dir / out)
            warnings += [f"{out}: {w}" for w in sub_warnings]
    return warnings
