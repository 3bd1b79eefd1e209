"""Supplementary (not in the paper): how the action-skip length changes the GRU-DQN.

The runs are the GRU-DQN with skip 1 (``dqn_gru``) and skip 10 (``dqn_gru_skip``) of the
main grid. Added to them are runs of ``dqn_gru_skip`` with other skips, made by
``make skip-sweep`` under ``<data>/supplementary/skip_sweep/skip<k>/``. All of them are
compared at one checkpoint: the sweep runs' last (``sweep_checkpoint``; ``make skip-sweep``
trains to 1000 episodes), which the main grid also evaluates. The runs must differ only in
``agent.action_skip``, and in their episode and checkpoint counts. Anything else that differs
is refused: otherwise the comparison would mix two changes.

This is exploratory. Each row is tested against skip 1 (Welch, Holm over the rows), and the
report labels it as supplementary.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from repro import layout
from repro.artifacts import CorruptFileError, read_manifest
from repro.report import stats
from repro.report.data import Dataset, load
from repro.report.tables import (
    SEED_SUMMARY_COLUMNS,
    csv_text,
    fmt_ci,
    fmt_pct,
    fmt_value,
    per_seed_eval,
    seed_summary,
)
from repro.schema import CONTROL_TIMESTEP

SWEEP_SUBDIR = layout.SKIP_SWEEP
CHECKPOINT = 500  # where sweep runs that do not say (no grid.json) are compared
GRU_METHODS = ("dqn_gru", "dqn_gru_skip")  # history 4, GRU; they differ only in the skip
COLUMNS = [
    "action_skip",
    "seconds_held",
    "episodes",
    *SEED_SUMMARY_COLUMNS,
    "time_vs_skip1_t",
    "time_vs_skip1_p_holm",
    "time_vs_skip1_cohens_d",
    "source",
]


def _comparable(config: dict) -> dict:
    """The run config without what a sweep may vary (skip, method name, run length)."""
    c = copy.deepcopy(config)
    for key in ("method", "episodes", "checkpoints"):
        c.pop(key, None)
    c.get("agent", {}).pop("action_skip", None)
    return c


def _rows(ds: Dataset, checkpoint: int, source: str) -> list[dict]:
    per_seed = per_seed_eval(ds)
    rows = []
    for (method, seed), run in sorted(ds.runs.items()):
        if method not in GRU_METHODS or not run.finished or checkpoint not in run.evals:
            continue
        config = (read_manifest(run.path) or {}).get("config")
        if not isinstance(config, dict) or "action_skip" not in config.get("agent", {}):
            raise CorruptFileError(f"{run.path}/manifest.json: no run config with a skip")
        sel = per_seed[
            (per_seed["method"] == method)
            & (per_seed["seed"] == seed)
            & (per_seed["episodes"] == checkpoint)
        ].iloc[0]
        rows.append(
            {
                "action_skip": int(config["agent"]["action_skip"]),
                "seed": int(seed),
                "success_rate": float(sel["success_rate"]),
                "time_to_goal_s": float(sel["time_to_goal_s"]),
                "source": source,
                "_config": _comparable(config),
                "_dir": run.path,
            }
        )
    return rows


def sweep_per_seed(main: Dataset, checkpoint: int = CHECKPOINT) -> tuple[pd.DataFrame, list[str]]:
    """One row per (action_skip, seed) evaluated at ``checkpoint``, from the main grid
    (``main``) and every ``supplementary/skip_sweep/*`` data directory beside its runs, and
    the warnings of those directories (unfinished runs are left out and named there).
    Raises ``CorruptFileError`` when two runs differ in more than the skip, or when one
    (skip, seed) appears twice."""
    rows = _rows(main, checkpoint, "main grid")
    warnings = []
    for sub in sorted(p for p in (Path(main.data_dir) / SWEEP_SUBDIR).glob("*") if p.is_dir()):
        ds = load(sub)
        name = str(SWEEP_SUBDIR / sub.name)
        warnings += [f"{name}: {w}" for w in ds.warnings]
        rows += _rows(ds, checkpoint, name)
    if not rows:
        raise FileNotFoundError(f"{main.data_dir / SWEEP_SUBDIR}: no finished GRU runs to compare")
    reference = rows[0]
    seen = set()
    for r in rows:
        if r["_config"] != reference["_config"]:
            raise CorruptFileError(
                f"{r['_dir']}: differs from {reference['_dir']} in more than agent.action_skip"
            )
        key = (r["action_skip"], r["seed"])
        if key in seen:
            raise CorruptFileError(f"{r['_dir']}: skip {key[0]}, seed {key[1]} appears twice")
        seen.add(key)
    frame = pd.DataFrame(rows).drop(columns=["_config", "_dir"])
    frame = frame.sort_values(["action_skip", "seed"], kind="stable").reset_index(drop=True)
    return frame, warnings


def sweep_table(per_seed: pd.DataFrame, checkpoint: int = CHECKPOINT) -> pd.DataFrame:
    """Per skip: means over seeds with 95% t-intervals; time to goal tested against skip 1
    (Welch, Holm-corrected over the other skips, Cohen's d)."""
    base = per_seed.loc[per_seed["action_skip"] == 1, "time_to_goal_s"].to_numpy(dtype=float)
    rows = []
    for skip, sel in per_seed.groupby("action_skip", sort=True):
        tt = sel["time_to_goal_s"].to_numpy(dtype=float)
        tt = tt[np.isfinite(tt)]
        t, p = (math.nan, math.nan) if skip == 1 else stats.welch(tt, base)
        rows.append(
            {
                "action_skip": int(skip),
                "seconds_held": round(skip * CONTROL_TIMESTEP, 6),
                "episodes": checkpoint,
                **seed_summary(sel),
                "time_vs_skip1_t": t,
                "_p": p,
                "time_vs_skip1_cohens_d": math.nan if skip == 1 else stats.cohens_d(tt, base),
                "source": ", ".join(sorted(set(sel["source"]))),
            }
        )
    holm = stats.holm([r["_p"] for r in rows])
    for r, ph in zip(rows, holm, strict=True):
        r["time_vs_skip1_p_holm"] = float(ph)
        del r["_p"]
    return pd.DataFrame(rows, columns=COLUMNS)


def sweep_csv(table: pd.DataFrame) -> str:
    return csv_text(table[COLUMNS])


def sweep_markdown(table: pd.DataFrame, per_seed: pd.DataFrame) -> str:
    ckpt = int(table["episodes"].iloc[0]) if len(table) else 0
    lines = [
        f"# Supplementary: action-skip length, GRU-DQN after {ckpt} episodes",
        "",
        "Not in the paper (exploratory). The GRU-DQN (history 4) with a new greedy action "
        "every k control steps of 0.2 s. Skip 1 is `dqn_gru` and skip 10 is `dqn_gru_skip` "
        "of the main grid, and the other skips come from `make skip-sweep`. The runs differ "
        "only in `agent.action_skip` and the run length (checked). Evaluation is Table IV's "
        "protocol (the same "
        "100 fixed cases). Brackets are 95% t-intervals over seeds. Time to goal "
        "is tested against skip 1 with Welch's t-test, Holm-corrected over the rows; Cohen's "
        "d uses the pooled SD over seeds. Generated by `make figures` "
        "(`repro/report/sweep.py`).",
        "",
        "| skip | action held, s | seeds | success rate | time to goal, s | vs skip 1: "
        "Welch t | Holm p | Cohen's d | runs from |",
        "|---:|---:|---:|---|---|---:|---:|---:|---|",
    ]
    for r in table.itertuples(index=False):
        # The same cell formats as Table IV.
        sr = fmt_pct(r.success_rate) + fmt_ci(
            100 * r.success_rate_ci_low, 100 * r.success_rate_ci_high, ".1f"
        )
        tt = fmt_value(r.time_to_goal_s, ".2f") + fmt_ci(
            r.time_to_goal_ci_low, r.time_to_goal_ci_high, ".2f"
        )
        lines.append(
            f"| {r.action_skip} | {r.seconds_held:.1f} | {r.seeds} | {sr} | {tt} | "
            f"{fmt_value(r.time_vs_skip1_t, '.3g')} | {fmt_value(r.time_vs_skip1_p_holm, '.3g')} | "
            f"{fmt_value(r.time_vs_skip1_cohens_d, '.3g')} | {r.source} |"
        )
    lines += ["", "Per seed (success rate, time to goal in s):", ""]
    seeds = sorted(per_seed["seed"].unique())
    lines.append("| skip | " + " | ".join(f"seed {s}" for s in seeds) + " |")
    lines.append("|---:|" + "---:|" * len(seeds))
    for skip, sel in per_seed.groupby("action_skip", sort=True):
        by_seed = {int(r.seed): r for r in sel.itertuples(index=False)}
        cells = [
            f"{100 * by_seed[s].success_rate:.0f}%, {fmt_value(by_seed[s].time_to_goal_s, '.2f')}"
            if s in by_seed
            else "–"
            for s in seeds
        ]
        lines.append(f"| {skip} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def sweep_checkpoint(data_dir: str | Path) -> int:
    """The checkpoint every sweep directory under ``data_dir`` reaches (its grid.json's
    last), ``CHECKPOINT`` where none says."""
    lasts = []
    for sub in sorted(p for p in (Path(data_dir) / SWEEP_SUBDIR).glob("*") if p.is_dir()):
        spec = sub / layout.GRID_SPEC
        if spec.exists():
            try:
                lasts.append(max(int(c) for c in json.loads(spec.read_text())["checkpoints"]))
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise CorruptFileError(f"{spec}: unreadable ({e})") from e
    return min(lasts) if lasts else CHECKPOINT


def has_sweep(data_dir: str | Path) -> bool:
    root = Path(data_dir) / SWEEP_SUBDIR
    return root.is_dir() and any(p.is_dir() for p in root.iterdir())
