"""Report: Fig. 6, Fig. 7, success rate, trajectories and Table IV from the grid's CSV files.

Reads CSV only and imports neither torch nor the simulator (tested), so it runs wherever the
data directory is; the cylinders' geometry comes from ``repro.schema``.
``make_all`` raises ``repro.artifacts.CorruptFileError`` (one line, naming the file) when a
finished run's files do not match its manifest or a CSV is malformed.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from repro import layout
from repro.artifacts import atomic_write_text
from repro.report import (
    conditions,
    gifs,
    mechanism,
    regimes,
    robotis,
    rule_goals,
    screen,
    stats,
    sweep,
    training,
)
from repro.report.claims import (
    attribution_markdown,
    attribution_table,
    claims_markdown,
    claims_table,
)
from repro.report.data import Dataset, load
from repro.report.figures import figure_paths, make_figures, write_figure
from repro.report.tables import (
    csv_text,
    per_seed_eval,
    table_iv,
    table_iv_csv,
    table_iv_markdown,
    without_skipping_table,
)

__all__ = ["Dataset", "load", "make_all", "stats"]


# In each output directory, the files the last ``make_all`` wrote there (relative paths, one
# a line). An output listed there that a call does not write again is stale (its data left)
# and is removed; nothing make_all did not write is ever touched (``figures/gifs/``, a
# user's own files).
RECORD = ".generated"


def make_all(data_dir, figures_dir, tables_dir) -> list[str]:
    """Write every figure (``figures_dir``) and Table IV as CSV and markdown (``tables_dir``),
    the claims, what training episodes end in, and the supplementary skip sweep and
    dense-checkpoint runs when ``data_dir`` holds them (``supplementary/``).

    Everything is first written into temporary directories next to the outputs and only
    renamed into place once all of it succeeded, so a failure leaves the previous set whole.
    Then the outputs of an earlier call that this one did not write (listed in each output
    directory's ``RECORD``: a regime or supplementary grid whose data left) are removed, so
    the outputs are exactly what the data gives. Returns the warnings (missing, unfinished
    or partial runs), which are also printed to stderr; whatever data is present is still
    drawn.
    """
    finals = [Path(figures_dir), Path(tables_dir)]
    staged = []
    try:
        for final in finals:
            final.parent.mkdir(parents=True, exist_ok=True)
            _remove_abandoned_staging(final)
            prefix = f".{final.name}.tmp-{os.getpid()}-"
            staged.append(Path(tempfile.mkdtemp(dir=final.parent, prefix=prefix)))
        top = layout.grid_at(data_dir)
        warnings = _make_all(top, layout.grids(data_dir), staged[0], staged[1])
        written = set()
        for tmp, final in zip(staged, finals, strict=True):
            for f in sorted(p for p in tmp.rglob("*") if p.is_file()):
                target = final / f.relative_to(tmp)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(f, target)
                written.add(target.resolve())
        # Both directories' files count as written for each (they may be one, or nested).
        for final in dict.fromkeys(f.resolve() for f in finals):
            _remove_stale(final, written)
    finally:
        for tmp in staged:
            shutil.rmtree(tmp, ignore_errors=True)
    return warnings


ABANDONED_AFTER_S = 24 * 3600  # a staging directory without its writer's PID (older code)


def _remove_abandoned_staging(final: Path) -> None:
    """Remove the staging directories of ``final`` left by a killed run (SIGKILL skips the
    cleanup): those whose writer (the PID in their name) is gone, and nameless ones older
    than a day; a staging directory of a figures run still going is left alone."""
    for tmp in final.parent.glob(f".{final.name}.tmp-*"):
        pid = tmp.name.removeprefix(f".{final.name}.tmp-").split("-")[0]
        if pid.isdigit():
            abandoned = not _alive(int(pid))
        else:
            abandoned = time.time() - tmp.stat().st_mtime > ABANDONED_AFTER_S
        if abandoned and tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process
    return True


def _remove_stale(final: Path, written: set[Path]) -> None:
    """Remove the files ``final``'s record lists that are not in ``written`` (and directories
    this empties), then record the written files below ``final``."""
    record = final / RECORD
    listed = record.read_text().splitlines() if record.is_file() else []
    emptied = set()
    for name in listed:
        f = (final / name).resolve()
        if f in written or final not in f.parents or not f.is_file():
            continue
        f.unlink()
        print(f"removed {f}: no data for it any more", file=sys.stderr)
        emptied.update(d for d in f.parents if final in d.parents)
    for d in sorted(emptied, key=lambda d: len(d.parts), reverse=True):
        if not any(d.iterdir()):
            d.rmdir()
    mine = sorted(str(f.relative_to(final)) for f in written if final in f.parents)
    atomic_write_text(record, "".join(f"{name}\n" for name in mine))


def _make_all(
    grid: layout.Grid, grids: list, figures_dir, tables_dir, collected: list | None = None
) -> list[str]:
    """One grid's outputs, then its regimes' and its supplementary grids' (``grids``: every
    grid of the data directory; ``collected`` gathers each grid's claims for the short answer,
    which the top-level call writes)."""
    top = collected is None
    collected = [] if top else collected
    data_dir = grid.path
    ds = load(data_dir)
    warnings = list(ds.warnings)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    per_seed = per_seed_eval(ds)
    table = table_iv(ds, per_seed)
    tables_dir = Path(tables_dir)
    atomic_write_text(tables_dir / "table_iv.csv", table_iv_csv(table))
    name, root = grid.condition, grid.conditions_root
    references = conditions.reference_rows(root, name)
    # The skipping runs evaluated with skip 1 (the sweep's without_skipping family).
    no_skip_cases = conditions.without_skipping_cases(grid)
    no_skip_seeds = conditions.without_skipping_per_seed(no_skip_cases)
    atomic_write_text(
        tables_dir / "table_iv.md",
        table_iv_markdown(
            ds,
            table,
            per_seed,
            warnings,
            references,
            without_skipping_table(no_skip_seeds),
            no_skip_seeds,
        ),
    )
    claims = claims_table(ds, per_seed, no_skip_seeds, no_skip_cases)
    rule_cases = {
        rule: cases
        for rule in regimes.TESTED_RULES
        if (cases := conditions.reference_cases(root, name, rule)) is not None
    }
    collected.append(
        regimes.Regime(name, ds, per_seed, claims, references, rule_cases, no_skip_cases)
    )
    attribution = attribution_table(ds, per_seed)
    claims_text = claims_markdown(claims)
    if why := regimes.interim(ds):  # a grid in progress: its verdicts are not the grid's
        title, _, rest = claims_text.partition("\n\n")
        claims_text = (
            f"{title}\n\n**{why[0].upper() + why[1:]} in the short answer.** The verdicts below "
            "use only the runs finished so far; the grid's tests are declared for all of its "
            f"runs.\n\n{rest}"
        )
    if len(attribution):
        claims_text += attribution_markdown(attribution)
    atomic_write_text(tables_dir / "claims.md", claims_text)
    outcomes = training.outcomes_table(ds, training.per_seed_outcomes(ds))
    if len(outcomes):
        atomic_write_text(tables_dir / "training_outcomes.csv", csv_text(outcomes))
        atomic_write_text(
            tables_dir / "training_outcomes.md", training.outcomes_markdown(ds, outcomes)
        )
    warnings += rule_goals.write(ds, root, name, tables_dir)
    if sweep.has_sweep(data_dir):
        at = sweep.sweep_checkpoint(data_dir)
        sweep_seeds, sweep_warnings = sweep.sweep_per_seed(ds, at)
        for w in sweep_warnings:
            print(f"warning: {w}", file=sys.stderr)
        warnings += sweep_warnings
        sweep_table = sweep.sweep_table(sweep_seeds, at)
        atomic_write_text(tables_dir / "skip_sweep.csv", sweep.sweep_csv(sweep_table))
        atomic_write_text(
            tables_dir / "skip_sweep.md", sweep.sweep_markdown(sweep_table, sweep_seeds)
        )
    make_figures(ds, table, per_seed, Path(figures_dir), references, layout.regime_title(name))
    if screen.has_screen(data_dir):
        screen.write_screen(data_dir, tables_dir, atomic_write_text)
    if robotis.has_robotis_screen(data_dir):
        robotis.write(data_dir, tables_dir, atomic_write_text)
    if conditions.has_conditions(data_dir) and len(seeds := conditions.per_seed(data_dir)):
        # (a sweep writes its conditions.json before its first evaluation)
        ctable = conditions.conditions_table(data_dir, seeds)
        atomic_write_text(tables_dir / "conditions.csv", conditions.conditions_csv(ctable))
        atomic_write_text(
            tables_dir / "conditions.md", conditions.conditions_markdown(data_dir, ctable)
        )
        means, slopes = mechanism.skip_latency_tables(seeds)
        if len(slopes):
            atomic_write_text(tables_dir / "skip_latency.csv", mechanism.skip_latency_csv(means))
            atomic_write_text(
                tables_dir / "skip_latency.md", mechanism.skip_latency_markdown(means, slopes)
            )
        write_figure(
            lambda: conditions.conditions_figure(data_dir, ctable),
            *figure_paths(figures_dir, "conditions"),
        )
    # Other training regimes (`make reproduce PROFILE=... STAGE=...`: data/<regime>/runs/):
    # their own Table IV, claims and figures, in figures/<regime>/ and paper_tables/<regime>/.
    regimes_here = [g for g in grids if g.kind == layout.REGIME] if grid.kind == layout.MAIN else []
    for sub in regimes_here:
        name = sub.path.name
        sub_warnings = _make_all(sub, grids, Path(figures_dir) / name, tables_dir / name, collected)
        warnings += [f"{name}: {w}" for w in sub_warnings]
    if top:
        atomic_write_text(tables_dir / "short_answer.md", regimes.short_answer_markdown(collected))
        atomic_write_text(tables_dir / "headline.md", regimes.headline_markdown(collected))
        # The README's GIF captions, from the evaluation rows the GIFs show.
        if rows := gifs.case_rows(ds):
            atomic_write_text(
                Path(figures_dir) / "gifs" / gifs.CAPTIONS, gifs.captions_markdown(rows)
            )
        write_figure(
            lambda: regimes.regimes_figure(collected), *figure_paths(figures_dir, "regimes")
        )
    # Supplementary re-runs with dense checkpoints (`make checkpoint-curve`): their own
    # Table IV and figures, one row per checkpoint.
    for sub in grids:
        if sub.kind == layout.CHECKPOINT_CURVE and sub.owner == data_dir:
            out = sub.path.relative_to(data_dir)
            sub_warnings = _make_all(sub, grids, Path(figures_dir) / out, tables_dir / out, [])
            warnings += [f"{out}: {w}" for w in sub_warnings]
    return warnings
