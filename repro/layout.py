"""Where everything lives under a data directory: the one owner of the layout of ``data/``.

    <data>/                                 the main grid: the ideal task, stage 1
      grid.json                             what ``repro reproduce`` was asked for
      runs/<method>/seed<k>/                one training run (the files below)
      <regime>/                             another regime's grid, same shape (``regime_name``:
                                            ros_gazebo, ros_gazebo_stage2, ideal_stage3, ...)
      screen/ros_gazebo_stage<N>/           the obstacle screen's grids
      robotis_screen/                       the ROBOTIS screen's grid; baselines/ its rules
      conditions/<condition>/<source>/<method>/seed<k>/eval_<n>.{csv,json}
                                            the conditions sweep (cached evaluations)
      [<regime>/]supplementary/<method>_checkpoints/        dense-checkpoint re-runs
      [<regime>/]supplementary/skip_sweep/skip<k>/          the skip sweep

A run directory (``run_dir``) holds config.json, episodes.csv, timing.csv, at each checkpoint
n ``checkpoint_<n>.pt``, ``eval_<n>.csv`` and ``paths_<n>.csv``, while training ``snapshot/``
and ``.lock``, and at the end ``manifest.json``. Paths only: nothing here reads a file's
content, and it imports nothing heavy (the report and the CLI import it before torch).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from repro import schema

# -- a grid directory -------------------------------------------------------------------------
RUNS = "runs"
GRID_SPEC = "grid.json"
CONDITIONS = "conditions"
SUPPLEMENTARY = "supplementary"
SCREEN = "screen"
ROBOTIS_SCREEN = "robotis_screen"
BASELINES = "baselines"  # the reference rules' evaluations (of a sweep, of the ROBOTIS screen)
SKIP_SWEEP = Path(SUPPLEMENTARY) / "skip_sweep"
CHECKPOINT_CURVE_SUFFIX = "_checkpoints"
# Names under a data directory that are not regimes of its own.
RESERVED = (RUNS, CONDITIONS, SUPPLEMENTARY, SCREEN, ROBOTIS_SCREEN)

# -- a run directory --------------------------------------------------------------------------
MANIFEST = "manifest.json"
CONFIG = "config.json"
EPISODES = "episodes.csv"
TIMING = "timing.csv"
FAILED = "failed.json"
SNAPSHOT = "snapshot"
LOCK = ".lock"
CHECKPOINT_FILES = (("checkpoint", "pt"), ("eval", "csv"), ("paths", "csv"))
"""What a run writes at each checkpoint n: ``<kind>_<n>.<ext>``."""
_SEED_DIR = re.compile(r"^seed(\d+)$")
_CHECKPOINT_FILE = re.compile(r"^(checkpoint|eval|paths)_(\d+)\.(pt|csv)$")


# -- training regimes -------------------------------------------------------------------------
MAIN_PROFILE, MAIN_STAGE = "ideal", 1
_REGIME = re.compile(r"^(ideal|ros_gazebo)(?:_stage(\d+))?$")


def regime_name(profile: str = MAIN_PROFILE, stage: int = MAIN_STAGE) -> str:
    """The regime's name: ``ideal``, ``ros_gazebo``, ``ideal_stage3``, ``ros_gazebo_stage2``;
    also the conditions sweep's name of that task and (but for ``ideal``) its directory."""
    return profile if stage == 1 else f"{profile}_stage{stage}"


def parse_regime(name: str) -> tuple[str, int] | None:
    """``regime_name``'s inverse: (profile, stage), or None for another name."""
    m = _REGIME.match(name)
    if m is None or m.group(1) not in schema.ENV_PROFILES or m.group(2) == "1":
        return None
    return m.group(1), int(m.group(2) or 1)


def regime_title(name: str) -> str:
    """A regime directory's name as a reader's column header: what the regime's task is."""
    if name == ROBOTIS_SCREEN:
        return "paper's loop, stage 1, ROBOTIS learner (screen)"
    regime = parse_regime(name)
    if regime is None:
        return name
    profile, stage = regime
    loop = "ideal task" if profile == "ideal" else "paper's loop"
    return f"{loop}, stage {stage}" + (" (obstacles)" if stage != 1 else "")


def regime_dir(data: str | Path, profile: str = MAIN_PROFILE, stage: int = MAIN_STAGE) -> Path:
    """Where ``repro reproduce --profile P --stage N`` puts its grid under ``data``: ``data``
    itself for the ideal task's stage 1, else ``data/<regime_name>``."""
    if (profile, stage) == (MAIN_PROFILE, MAIN_STAGE):
        return Path(data)
    return Path(data) / regime_name(profile, stage)


def screen_dir(data: str | Path, stage: int) -> Path:
    """The obstacle screen's grid of ``stage`` (in the paper's loop)."""
    return Path(data) / SCREEN / regime_name("ros_gazebo", stage)


def robotis_screen_dir(data: str | Path) -> Path:
    return Path(data) / ROBOTIS_SCREEN


def checkpoint_curve_dir(data: str | Path, method: str) -> Path:
    return Path(data) / SUPPLEMENTARY / f"{method}{CHECKPOINT_CURVE_SUFFIX}"


def skip_sweep_dir(grid: str | Path) -> Path:
    return Path(grid) / SKIP_SWEEP


# -- runs -------------------------------------------------------------------------------------
def run_dir(runs: str | Path, method: str, seed: int) -> Path:
    """``<runs>/<method>/seed<k>``: one run of a grid's ``runs/``."""
    return Path(runs) / method / f"seed{seed}"


def parse_seed_dir(name: str) -> int | None:
    """The seed of a ``seed<k>`` directory name, or None."""
    m = _SEED_DIR.match(name)
    return int(m.group(1)) if m else None


def checkpoint_file(kind: str, episode: int) -> str:
    """``checkpoint_<n>.pt``, ``eval_<n>.csv`` or ``paths_<n>.csv``."""
    ext = dict(CHECKPOINT_FILES)[kind]
    return f"{kind}_{episode}.{ext}"


def checkpoint_path(run: str | Path, episode: int) -> Path:
    return Path(run) / checkpoint_file("checkpoint", episode)


def eval_path(run: str | Path, episode: int) -> Path:
    return Path(run) / checkpoint_file("eval", episode)


def paths_path(run: str | Path, episode: int) -> Path:
    return Path(run) / checkpoint_file("paths", episode)


def checkpoint_files(checkpoints) -> list[str]:
    """The files a run writes at each of ``checkpoints`` (weights, evaluation, paths)."""
    return [checkpoint_file(kind, c) for c in checkpoints for kind, _ in CHECKPOINT_FILES]


def parse_checkpoint_file(name: str) -> tuple[str, int] | None:
    """(kind, episode) of a ``checkpoint_files`` name, or None for another file."""
    m = _CHECKPOINT_FILE.match(name)
    if m is None or dict(CHECKPOINT_FILES)[m.group(1)] != m.group(3):
        return None
    return m.group(1), int(m.group(2))


def checkpoints_in(run: str | Path, kind: str = "checkpoint") -> list[int]:
    """The episodes of a run's ``kind`` files on disk, in order."""
    found = (parse_checkpoint_file(p.name) for p in Path(run).glob(f"{kind}_*"))
    return sorted(f[1] for f in found if f is not None and f[0] == kind)


# -- the conditions sweep ---------------------------------------------------------------------
def conditions_list_path(data: str | Path) -> Path:
    """The sweep's fixed list of conditions (``repro.conditions.conditions``), in order."""
    return Path(data) / CONDITIONS / "conditions.json"


def conditions_eval_path(
    data: str | Path, condition: str, source: str, method: str, seed: int, checkpoint: int
) -> Path:
    """One cached evaluation of the sweep (its spec: the same path with ``.json``)."""
    runs = conditions_source_dir(data, condition, source)
    return eval_path(run_dir(runs, method, seed), checkpoint)


def condition_dir(data: str | Path, condition: str) -> Path:
    """One condition's evaluations: ``<source>/<method>/seed<k>/eval_<n>.csv``."""
    return Path(data) / CONDITIONS / condition


def conditions_source_dir(data: str | Path, condition: str, source: str) -> Path:
    return condition_dir(data, condition) / source


# -- grids ------------------------------------------------------------------------------------
MAIN, REGIME, SCREEN_GRID, CHECKPOINT_CURVE, SKIP_SWEEP_GRID = (
    "main",
    "regime",
    "screen",
    "checkpoint curve",
    "skip sweep",
)
MAIN_SOURCE = RUNS  # the conditions sweep's name of the main grid's runs


@dataclass(frozen=True)
class Grid:
    """One grid: a directory holding ``runs/`` (and, from ``repro reproduce``, grid.json)."""

    path: Path
    kind: str  # MAIN, REGIME, SCREEN_GRID, CHECKPOINT_CURVE or SKIP_SWEEP_GRID
    owner: Path | None = None  # a supplementary grid's: the grid it supplements

    @property
    def runs(self) -> Path:
        return self.path / RUNS

    def run(self, method: str, seed: int) -> Path:
        return run_dir(self.runs, method, seed)

    @property
    def condition(self) -> str:
        """The sweep's condition that is this grid's own task (for its reference rows):
        the regime's name, ``ideal`` for every other grid."""
        return self.path.name if self.kind == REGIME else regime_name()

    @property
    def is_robotis_screen(self) -> bool:
        return self.kind == SCREEN_GRID and self.path.name == ROBOTIS_SCREEN

    @property
    def swept(self) -> bool:
        """Whether the conditions sweep evaluates this grid's runs: the main grid, each
        regime and the ROBOTIS screen (not the obstacle screens nor the supplementary)."""
        return self.kind in (MAIN, REGIME) or self.is_robotis_screen

    @property
    def conditions_root(self) -> Path:
        """The data directory whose conditions sweep holds this grid's evaluations: the one
        above a regime or the ROBOTIS screen, every other grid's own."""
        return self.path.parent if self.kind == REGIME or self.is_robotis_screen else self.path

    @property
    def source(self) -> str:
        """The sweep's name of this grid's runs: ``runs`` in the grid's own sweep, else the
        grid's directory name."""
        return MAIN_SOURCE if self.conditions_root == self.path else self.path.name


def grids(data: str | Path) -> list[Grid]:
    """Every grid with a ``runs/`` directory under ``data``, in a fixed order: the main grid
    and its supplementary grids, each regime (sorted) and its own, then the screens."""
    root = Path(data)
    if not root.is_dir():
        return []
    main = [Grid(root, MAIN)]
    regimes = [
        Grid(d, REGIME) for d in sorted(root.iterdir()) if d.is_dir() and d.name not in RESERVED
    ]
    screens = [Grid(d, SCREEN_GRID) for d in sorted((root / SCREEN).glob("*")) if d.is_dir()]
    screens.append(Grid(robotis_screen_dir(root), SCREEN_GRID))
    found = []
    for g in main + regimes:
        found.append(g)
        for d in sorted((g.path / SUPPLEMENTARY).glob(f"*{CHECKPOINT_CURVE_SUFFIX}")):
            found.append(Grid(d, CHECKPOINT_CURVE, g.path))
        for d in sorted(skip_sweep_dir(g.path).glob("*")):
            found.append(Grid(d, SKIP_SWEEP_GRID, g.path))
    return [g for g in found + screens if g.runs.is_dir()]


def grid_at(path: str | Path) -> Grid:
    """The grid a directory named on its own holds (``repro figures --data data/ros_gazebo``):
    a regime's when its name is one (``parse_regime``), else a main grid."""
    path = Path(path)
    regime = parse_regime(path.name)
    is_regime = regime is not None and regime != (MAIN_PROFILE, MAIN_STAGE)
    return Grid(path, REGIME if is_regime else MAIN)


# -- outside data/ ----------------------------------------------------------------------------
def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/repro`` (default ``~/.cache/repro``): outputs that are not committed
    data (evaluations of committed runs, inductor's compiled code)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "repro"
