"""Loading the training grid's CSV output (``<data>/runs/<method>/seed<k>/``) for the report.

Finished runs (with ``manifest.json``) are verified against their checksums and refused on
mismatch (``CorruptFileError``); unfinished runs are used as they are (their files are written
atomically) and named in a warning, as are expected runs that are missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from repro import layout
from repro.artifacts import (
    MANIFEST,
    CorruptFileError,
    check_place,
    csv_rows,
    read_json,
    verify_run,
)
from repro.schema import EPISODE_COLUMNS, EVAL_COLUMNS, PATH_COLUMNS, method_sort_key


def read_csv_checked(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    """Read a CSV, refusing (CorruptFileError naming the file) truncated or malformed ones."""
    csv_rows(path)  # raises on a file without its final newline (truncated)
    try:
        frame = pd.read_csv(path)
    except (OSError, ValueError, pd.errors.ParserError) as e:
        raise CorruptFileError(f"{path}: unreadable CSV ({e})") from e
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        raise CorruptFileError(f"{path}: missing columns {', '.join(missing)}")
    # Every column of the schema is numeric: a stray word ("yes") would only fail later,
    # inside a mean, with a traceback.
    words = [c for c in columns if len(frame) and not pd.api.types.is_numeric_dtype(frame[c])]
    if words:
        raise CorruptFileError(f"{path}: non-numeric values in column(s) {', '.join(words)}")
    return frame


@dataclass
class Run:
    """One training run: its episode log, evaluations and (lazily read) evaluation paths."""

    method: str
    seed: int
    path: Path
    finished: bool
    episodes: pd.DataFrame | None
    evals: dict[int, pd.DataFrame] = field(default_factory=dict)
    path_files: dict[int, Path] = field(default_factory=dict)
    config: dict | None = None  # the manifest's config (finished), else config.json

    @property
    def name(self) -> str:
        return f"runs/{self.method}/seed{self.seed}"

    def paths(self, checkpoint: int) -> pd.DataFrame | None:
        """Evaluation trajectories at ``checkpoint``; read on demand since only the figure
        of one seed per method needs them and they are the largest files."""
        f = self.path_files.get(checkpoint)
        return None if f is None else read_csv_checked(f, PATH_COLUMNS)


@dataclass
class Dataset:
    data_dir: Path
    runs: dict[tuple[str, int], Run]
    methods: list[str]  # expected and found, in report order
    seeds: list[int]  # expected seeds (per method)
    checkpoints: list[int]
    episodes: int | None  # expected episodes per run, when grid.json says
    warnings: list[str]
    expected_runs: int | None = None  # the (method, seed) pairs grid.json expects; None: unsaid
    method_seeds: dict[str, list[int]] = field(default_factory=dict)  # grid.json's, per method

    def runs_of(self, method: str) -> list[Run]:
        return [self.runs[k] for k in sorted(self.runs) if k[0] == method]

    @property
    def finished_runs(self) -> int:
        return sum(run.finished for run in self.runs.values())

    @property
    def complete(self) -> bool:
        """Every run the grid expects is finished (without grid.json: every run found)."""
        expected = len(self.runs) if self.expected_runs is None else self.expected_runs
        return self.finished_runs >= expected

    @property
    def stages(self) -> set[int]:
        """The arena stages the runs trained on (their recorded configs; 1 where unsaid)."""
        tasks = (run.config.get("task") or {} for run in self.runs.values() if run.config)
        return {int(task.get("stage", 1)) for task in tasks}


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# grid.json's fields (``repro.grid.write_spec``) and the type of their items.
GRID_LISTS = {"methods": str, "seeds": int, "checkpoints": int}


def _grid_problem(grid) -> str | None:
    """Why a parsed grid.json is not a grid spec, or None."""
    if not isinstance(grid, dict):
        return f"not a JSON object of the grid's spec, got {type(grid).__name__}"
    for key, kind in GRID_LISTS.items():
        values = grid.get(key) or []
        ok = isinstance(values, list) and all(
            isinstance(v, kind) and not isinstance(v, bool) for v in values
        )
        if not ok:
            return f"{key!r} must be a list of {kind.__name__}s, got {values!r}"[:200]
    if grid.get("episodes") is not None and not _is_int(grid["episodes"]):
        return f"'episodes' must be an integer, got {grid['episodes']!r}"
    per_method = grid.get("method_seeds", {})
    if not isinstance(per_method, dict) or not all(
        isinstance(v, list) and all(_is_int(s) for s in v) for v in per_method.values()
    ):
        return f"'method_seeds' must map methods to lists of seeds, got {per_method!r}"[:200]
    return None


def _recorded_config(run_dir: Path) -> dict | None:
    path = run_dir / layout.CONFIG
    if not path.exists():
        return None
    config = read_json(path)
    if not isinstance(config, dict):
        raise CorruptFileError(f"{path}: not a config object")
    return config


def _load_run(method: str, seed: int, run_dir: Path, warnings: list[str]) -> Run:
    """One run. Its manifest (finished) or config.json (unfinished) must name the method and
    seed of its path; evaluations that are not the run's own (not in its manifest, or at a
    checkpoint its config does not have: left by another config) are ignored with a warning."""
    finished = (run_dir / MANIFEST).exists()
    listed: set[str] = set()
    recorded = _recorded_config(run_dir)
    if finished:
        manifest = verify_run(run_dir)  # raises CorruptFileError naming the file that differs
        listed = set(manifest.get("files", {}))
        recorded = manifest.get("config") or recorded
        check_place(run_dir, manifest, run_dir / MANIFEST)
    if recorded is not None and recorded.get("method", method) != method:
        raise CorruptFileError(
            f"{run_dir}: a run of {recorded.get('method')!r} in the directory of {method!r}"
        )
    own = None
    if isinstance(recorded, dict) and "checkpoints" in recorded:
        cps = recorded["checkpoints"]
        if not (isinstance(cps, list) and all(_is_int(c) for c in cps)):
            raise CorruptFileError(f"{run_dir}: the run's checkpoints are not integers: {cps!r}")
        own = set(cps)
    ep_file = run_dir / layout.EPISODES
    episodes = read_csv_checked(ep_file, EPISODE_COLUMNS) if ep_file.exists() else None
    if episodes is not None:
        episodes = episodes.sort_values("episode", kind="stable").reset_index(drop=True)
    config = recorded if isinstance(recorded, dict) else None
    run = Run(method, seed, run_dir, finished, episodes, config=config)
    for f in sorted(run_dir.iterdir()):
        found = layout.parse_checkpoint_file(f.name)
        if found is None or found[0] == "checkpoint":
            continue
        kind, episode = found
        if finished and f.name not in listed:
            warnings.append(f"{run.name}/{f.name}: not listed in its manifest (ignored)")
            continue
        if own is not None and episode not in own:
            warnings.append(
                f"{run.name}/{f.name}: not a checkpoint of the run's config.json "
                "(left by another config; ignored)"
            )
            continue
        if kind == "eval":
            run.evals[episode] = read_csv_checked(f, EVAL_COLUMNS)
        else:
            run.path_files[episode] = f
    if finished and episodes is not None and ep_file.name not in listed:
        warnings.append(f"{run.name}/episodes.csv: not listed in its manifest (used unverified)")
    return run


def load(data_dir: str | Path) -> Dataset:
    """Read every run under ``data_dir/runs``; see the module docstring for the checks."""
    data_dir = Path(data_dir)
    runs_dir = data_dir / layout.RUNS
    warnings: list[str] = []
    grid: dict = {}
    grid_file = data_dir / layout.GRID_SPEC
    if grid_file.exists():
        grid = read_json(grid_file)
        if problem := _grid_problem(grid):
            raise CorruptFileError(f"{grid_file}: {problem}")
    if not runs_dir.is_dir():
        raise FileNotFoundError(f"{runs_dir}: no runs directory")

    runs: dict[tuple[str, int], Run] = {}
    for mdir in sorted(p for p in runs_dir.iterdir() if p.is_dir()):
        for sdir in sorted(p for p in mdir.iterdir() if p.is_dir()):
            seed = layout.parse_seed_dir(sdir.name)
            if seed is None:
                warnings.append(f"runs/{mdir.name}/{sdir.name}: not a seed<k> directory, ignored")
                continue
            run = _load_run(mdir.name, seed, sdir, warnings)
            runs[(run.method, run.seed)] = run
    if not runs and not grid:
        raise FileNotFoundError(f"{runs_dir}: no runs found")

    found_methods = {k[0] for k in runs}
    found_seeds = {k[1] for k in runs}
    exp_methods = list(grid.get("methods") or sorted(found_methods))
    exp_seeds = sorted(int(s) for s in (grid.get("seeds") or found_seeds))
    methods = sorted(set(exp_methods) | found_methods, key=method_sort_key)
    checkpoints = {int(c) for c in grid.get("checkpoints") or []}
    for run in runs.values():
        checkpoints |= set(run.evals)
    episodes = grid.get("episodes")

    per_method = grid.get("method_seeds") or {}
    expected = [(m, s) for m in exp_methods for s in per_method.get(m, exp_seeds)]
    for method, seed in expected:
        if (method, seed) not in runs:
            warnings.append(f"missing run: runs/{method}/seed{seed} (not drawn)")
    for key in sorted(runs, key=lambda k: (method_sort_key(k[0]), k[1])):
        run = runs[key]
        n_ep = 0 if run.episodes is None else len(run.episodes)
        lacking = sorted(checkpoints - set(run.evals))
        if not run.finished:
            have = ", ".join(map(str, sorted(run.evals))) or "none"
            of = f"/{episodes}" if episodes else ""
            warnings.append(
                f"unfinished run (no manifest.json): {run.name} "
                f"({n_ep}{of} episodes, evaluations at: {have})"
            )
        elif lacking:
            warnings.append(f"{run.name}: no eval_<n>.csv for checkpoints {lacking}")
        if run.episodes is None:
            warnings.append(f"{run.name}: no episodes.csv")
    return Dataset(
        data_dir=data_dir,
        runs=runs,
        methods=methods,
        seeds=exp_seeds,
        checkpoints=sorted(checkpoints),
        episodes=int(episodes) if episodes else None,
        warnings=warnings,
        expected_runs=len(set(expected) | set(runs)) if grid else None,
        method_seeds={m: sorted(int(s) for s in per_method.get(m, exp_seeds)) for m in exp_methods},
    )
