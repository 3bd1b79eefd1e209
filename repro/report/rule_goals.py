"""Which goals the learned agents reach, against the heading rule's: ``rule_goals.csv``/``.md``.

Where the heading rule fails some of a grid's Table IV cases (the obstacle stages), a
method's success rate alone does not say whether it learned more than heading to the goal:
it may reach the same goals the rule reaches. Per method at the grid's last checkpoint (mean
over seeds): the cases it solves, how many of them the rule solves too and how many the rule
fails, the mean goal distance of its solved and failed cases, and the cases any of its seeds
solves. The rule's per-case evaluation is the conditions sweep's, in the grid's own task
(``<data>/conditions/<condition>/baselines/heading_rule/``). Descriptive and exploratory:
no test here was fixed in advance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

from repro import layout
from repro.artifacts import CorruptFileError, atomic_write_text
from repro.report import conditions
from repro.report.data import Dataset, read_csv_checked
from repro.report.tables import csv_text, fmt_value
from repro.schema import EVAL_COLUMNS, method_label

RULE = conditions.BASELINES[0]  # the heading rule at skip 1
COLUMNS = [
    "method",
    "checkpoint",
    "seeds",
    "solved",
    "solved_of_rule_solved",
    "solved_of_rule_failed",
    "share_of_rule_solved",
    "share_of_rule_failed",
    "goal_distance_solved_m",
    "goal_distance_failed_m",
    "solved_by_any_seed",
    "solved_by_any_seed_of_rule_solved",
]


def rule_eval_path(reference_dir: str | Path, condition: str) -> Path:
    """The heading rule's per-case evaluation in ``condition`` (the sweep evaluates the rule,
    one deterministic policy, as seed 0 at checkpoint 0: ``repro.conditions``)."""
    return layout.conditions_eval_path(reference_dir, condition, layout.BASELINES, RULE, 0, 0)


def _cases(frame: pd.DataFrame, path: Path) -> pd.DataFrame:
    if frame["case"].duplicated().any():
        raise CorruptFileError(f"{path}: a case appears twice")
    return frame.set_index("case").sort_index()


def goals_table(ds: Dataset, rule: pd.DataFrame, rule_path: Path) -> pd.DataFrame:
    """One row per method with an evaluation at the grid's last checkpoint (``COLUMNS``);
    ``rule`` is the heading rule's evaluation of the same cases (read from ``rule_path``)."""
    rule = _cases(rule, rule_path)
    rule_solved = rule["success"] == 1
    checkpoint = max(ds.checkpoints)
    rows = []
    for method in ds.methods:
        per_seed = []
        for run in ds.runs_of(method):
            if checkpoint not in run.evals:
                continue  # the loader has warned about it
            where = f"{ds.data_dir / run.name}/eval_{checkpoint}.csv"
            ev = _cases(run.evals[checkpoint], Path(where))
            same_goals = ev.index.equals(rule.index) and np.allclose(
                ev[["goal_x", "goal_y"]], rule[["goal_x", "goal_y"]]
            )
            if not same_goals:
                raise CorruptFileError(f"{where}: not the cases of {rule_path}")
            per_seed.append(ev["success"] == 1)
        if not per_seed:
            continue
        solved = pd.concat(per_seed, axis=1, keys=range(len(per_seed)))  # cases x seeds
        seeds = [solved[k] for k in solved.columns]
        distance = rule["goal_distance_m"]
        any_seed = solved.any(axis=1)
        rows.append(
            {
                "method": method,
                "checkpoint": checkpoint,
                "seeds": solved.shape[1],
                "solved": solved.sum().mean(),
                "solved_of_rule_solved": solved.loc[rule_solved].sum().mean(),
                "solved_of_rule_failed": solved.loc[~rule_solved].sum().mean(),
                "share_of_rule_solved": solved.loc[rule_solved].mean().mean(),
                "share_of_rule_failed": solved.loc[~rule_solved].mean().mean(),
                # Per seed, then the mean over seeds (a seed without a success, or without a
                # failure, is left out of that column).
                "goal_distance_solved_m": _seed_mean(distance[s].mean() for s in seeds),
                "goal_distance_failed_m": _seed_mean(distance[~s].mean() for s in seeds),
                "solved_by_any_seed": int(any_seed.sum()),
                "solved_by_any_seed_of_rule_solved": int((any_seed & rule_solved).sum()),
            }
        )
    return pd.DataFrame(rows, columns=COLUMNS)


def _seed_mean(values) -> float:
    """The mean of the finite values (a mean over no case is NaN), NaN when none is."""
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _num(x: float, digits: int = 1) -> str:
    return fmt_value(x, f".{digits}f", missing="-")


def goals_markdown(
    ds: Dataset, table: pd.DataFrame, rule: pd.DataFrame, rule_path: Path, condition: str
) -> str:
    rule = _cases(rule, rule_path)
    ok = rule["success"] == 1
    n_ok, n_fail = int(ok.sum()), int((~ok).sum())
    dist = rule["goal_distance_m"]
    at = int(table["checkpoint"].iloc[0])
    lines = [
        "# Which goals the agents reach, against the heading rule's",
        "",
        f"Data: `{ds.data_dir}`, each run's `eval_{at}.csv` (the last checkpoint), against the "
        f"heading rule's evaluation of the same {len(rule)} cases in the same task (`{condition}` "
        f"of the conditions sweep). The heading rule solves {n_ok} of them (cases "
        f"{', '.join(str(c) for c in rule.index[ok])}); their goals are "
        f"{_num(dist[ok].mean(), 2)} m away on average, the {n_fail} it fails "
        f"{_num(dist[~ok].mean(), 2)} m. Per method, mean over seeds: the cases solved, how "
        f"many of them are among the rule's {n_ok} and among the other {n_fail} (and the "
        "share of each), the mean goal distance of the cases a seed solves and fails, and the "
        "cases that at least one seed solves. Descriptive and exploratory: no test here was "
        "fixed in advance. Generated by `make figures` (`repro/report/rule_goals.py`).",
        "",
        f"| method | seeds | cases solved | of the rule's {n_ok} | of the other {n_fail} | "
        "goal distance, solved (m) | goal distance, failed (m) | solved by any seed "
        "(of them the rule's) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in table.itertuples():
        lines.append(
            f"| {method_label(r.method)} | {r.seeds} | {_num(r.solved)} | "
            f"{_num(r.solved_of_rule_solved)} ({100 * r.share_of_rule_solved:.0f}%) | "
            f"{_num(r.solved_of_rule_failed)} ({100 * r.share_of_rule_failed:.0f}%) | "
            f"{_num(r.goal_distance_solved_m, 2)} | {_num(r.goal_distance_failed_m, 2)} | "
            f"{r.solved_by_any_seed} ({r.solved_by_any_seed_of_rule_solved}) |"
        )
    return "\n".join(lines) + "\n"


def write(
    ds: Dataset, reference_dir: str | Path, condition: str, tables_dir: str | Path
) -> list[str]:
    """Write ``rule_goals.csv``/``.md`` into ``tables_dir`` where the sweep has the heading
    rule's evaluation in ``condition`` and the rule fails some case (where it solves every
    case, every goal an agent reaches is one of the rule's: nothing to separate). Returns a
    warning (also printed) when the sweep evaluated other cases than the grid (another
    ``--eval-episodes``), and writes nothing then."""
    path = rule_eval_path(reference_dir, condition)
    if not path.is_file() or not ds.checkpoints:
        return []
    rule = read_csv_checked(path, EVAL_COLUMNS)
    if (rule["success"] == 1).all():
        return []
    at = max(ds.checkpoints)
    grid_cases = {len(run.evals[at]) for run in ds.runs.values() if at in run.evals}
    if grid_cases and grid_cases != {len(rule)}:
        warning = (
            f"{path}: {len(rule)} cases, the grid's evaluations at {at} episodes "
            f"{'/'.join(map(str, sorted(grid_cases)))}; no rule_goals.md (rerun the sweep "
            "with the grid's --eval-episodes)"
        )
        print(f"warning: {warning}", file=sys.stderr)
        return [warning]
    table = goals_table(ds, rule, path)
    if table.empty:
        return []
    tables_dir = Path(tables_dir)
    atomic_write_text(tables_dir / "rule_goals.csv", csv_text(table))
    atomic_write_text(
        tables_dir / "rule_goals.md", goals_markdown(ds, table, rule, path, condition)
    )
    return []
