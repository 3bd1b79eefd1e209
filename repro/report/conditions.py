"""The conditions sweep's report: ``conditions.csv``/``.md`` and ``figures/conditions.png``.

Reads ``<data>/conditions/`` (written by ``repro.conditions``: one evaluation CSV per policy
and condition, and ``conditions.json``, the fixed list in order). Per (condition, method,
checkpoint): the mean over seeds of the per-seed success rate with a 95% bootstrap CI over
seeds, the mean time to goal of the successful cases, and the collision and time-out rates.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from repro.artifacts import CorruptFileError
from repro.report import stats
from repro.report.data import read_csv_checked
from repro.report.tables import BOOTSTRAP_SEED, csv_text
from repro.schema import EVAL_COLUMNS, method_label, method_sort_key

COLUMNS = [
    "condition",
    "method",
    "checkpoint",
    "seeds",
    "success_rate",
    "success_rate_ci_low",
    "success_rate_ci_high",
    "time_to_goal_s",
    "collision_rate",
    "timeout_rate",
]
BASELINES = ("heading_rule", "heading_rule_skip10")  # the reference policies, not learned
WEAK_RULE = 0.8  # "the heading rule falls below 80% success"


def reference_rows(data_dir: str | Path, condition: str) -> pd.DataFrame:
    """The heading rules' rows of ``condition`` (e.g. ``ideal``, the Table IV protocol), for
    Table IV's reference rows; empty when the sweep has not been run."""
    if not has_conditions(data_dir):
        return pd.DataFrame(columns=COLUMNS)
    seeds = per_seed(data_dir, only=condition)
    if seeds.empty:
        return pd.DataFrame(columns=COLUMNS)
    seeds = seeds[seeds["method"].isin(BASELINES)]
    return conditions_table(data_dir, seeds)


def has_conditions(data_dir: str | Path) -> bool:
    return (Path(data_dir) / "conditions" / "conditions.json").exists()


def condition_list(data_dir: str | Path) -> list[dict]:
    path = Path(data_dir) / "conditions" / "conditions.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise CorruptFileError(f"{path}: unreadable ({e})") from e


def method_key(source: str, method: str) -> str:
    """The table's method name: the default grid's and the baselines' as they are, runs of
    another training regime as ``<source>/<method>``."""
    return method if source in ("runs", "baselines") else f"{source}/{method}"


def split_key(method: str) -> tuple[str, str]:
    """``method_key``'s inverse: (source, bare method name)."""
    source, _, bare = method.rpartition("/")
    return source or ("baselines" if bare in BASELINES else "runs"), bare


def label(method: str) -> str:
    if "/" in method:
        source, m = method.split("/", 1)
        return f"{method_label(m)}, trained {source}"
    return method_label(method)


PER_SEED_COLUMNS = [
    "condition",
    "method",
    "seed",
    "checkpoint",
    "success_rate",
    "time_to_goal_s",
    "collision_rate",
    "timeout_rate",
]


def per_seed(data_dir: str | Path, only: str | None = None) -> pd.DataFrame:
    """One row per (condition, method, seed, checkpoint) evaluation file (of the condition
    ``only``, when given)."""
    root = Path(data_dir) / "conditions"
    rows = []
    for cond in condition_list(data_dir):
        if only is not None and cond["name"] != only:
            continue
        for f in sorted((root / cond["name"]).glob("*/*/seed*/eval_*.csv")):
            ev = read_csv_checked(f, EVAL_COLUMNS)
            seed_dir, method_dir, source_dir = f.parent, f.parent.parent, f.parent.parent.parent
            ok = ev["success"].to_numpy(dtype=float) == 1
            collided = ev["collided"].to_numpy(dtype=float) == 1
            times = ev["time_to_goal_s"].to_numpy(dtype=float)[ok]
            rows.append(
                {
                    "condition": cond["name"],
                    "method": method_key(source_dir.name, method_dir.name),
                    "seed": int(seed_dir.name[4:]),
                    "checkpoint": int(f.stem.split("_")[1]),
                    "success_rate": ok.mean(),
                    "time_to_goal_s": float(times.mean()) if times.size else math.nan,
                    "collision_rate": collided.mean(),
                    "timeout_rate": (~ok & ~collided).mean(),
                }
            )
    return pd.DataFrame(rows, columns=PER_SEED_COLUMNS)  # columns even with no evaluation yet


def source_groups(methods: list[str]) -> list[tuple[str, list[str]]]:
    """The table's methods by training source (``runs``, ``ros_gazebo/runs``, ...), in
    order, each group led by the heading rules (shown with every source)."""
    rules = [m for m in methods if m in BASELINES]
    sources = dict.fromkeys(split_key(m)[0] for m in methods if m not in rules)
    if not sources:
        return [("baselines", rules)] if rules else []
    return [(src, rules + [m for m in methods if split_key(m)[0] == src]) for src in sources]


def source_title(source: str) -> str:
    if source == "baselines":
        return "The heading rule"
    where = "the ideal task, stage 1" if source == "runs" else f"`{source}`"
    return f"Trained in {where} (`data/{source}`)"


def _method_order(method: str) -> tuple:
    if method in BASELINES:
        return (0, BASELINES.index(method), "")
    source, _, m = method.rpartition("/")
    return (1, source, *method_sort_key(m))


def conditions_table(data_dir: str | Path, seeds: pd.DataFrame | None = None) -> pd.DataFrame:
    seeds = per_seed(data_dir) if seeds is None else seeds
    order = [c["name"] for c in condition_list(data_dir)]
    rows = []
    if len(seeds):
        for (cond, method, ckpt), g in seeds.groupby(["condition", "method", "checkpoint"]):
            sr = g["success_rate"].to_numpy(dtype=float)
            tt = g["time_to_goal_s"].to_numpy(dtype=float)
            tt = tt[np.isfinite(tt)]
            rows.append(
                {
                    "condition": cond,
                    "method": method,
                    "checkpoint": int(ckpt),
                    "seeds": len(g),
                    "success_rate": float(sr.mean()),
                    **dict(
                        zip(
                            ("success_rate_ci_low", "success_rate_ci_high"),
                            stats.bootstrap_ci(sr, seed=BOOTSTRAP_SEED),
                            strict=True,
                        )
                    ),
                    "time_to_goal_s": float(tt.mean()) if tt.size else math.nan,
                    "collision_rate": float(g["collision_rate"].mean()),
                    "timeout_rate": float(g["timeout_rate"].mean()),
                }
            )
    frame = pd.DataFrame(rows, columns=COLUMNS)
    if frame.empty:
        return frame
    key = frame.apply(lambda r: (order.index(r["condition"]), _method_order(r["method"])), axis=1)
    return frame.assign(_k=key).sort_values("_k", kind="stable").drop(columns="_k")


def conditions_csv(table: pd.DataFrame) -> str:
    return csv_text(table[COLUMNS])


def pct(x: float) -> str:
    return "-" if not np.isfinite(x) else f"{100 * x:.0f}%"


def conditions_markdown(data_dir: str | Path, table: pd.DataFrame) -> str:
    conds = condition_list(data_dir)
    methods = sorted(table["method"].unique(), key=_method_order) if len(table) else []
    success = {(r.condition, r.method): r for r in table.itertuples()}
    lines = [
        "# Conditions sweep: success rate per evaluation condition (evaluation only)",
        "",
        "Every policy is evaluated on the Table IV cases (100 fixed goals from the evaluation "
        "seed; random start poses only where named) under each condition; trained runs at their "
        "last checkpoint, mean over seeds (the heading rule is one deterministic policy). The "
        "list of conditions was fixed before any result in the ROS-Gazebo profile was seen "
        "(issue 11). `make conditions` writes this file.",
        "",
    ]
    weak = [
        c["name"]
        for c in conds
        if (c["name"], "heading_rule") in success
        and success[(c["name"], "heading_rule")].success_rate < WEAK_RULE
    ]
    lines.append(
        "**Where the heading rule (skip 1) falls below 80% success:** "
        + (", ".join(f"`{w}`" for w in weak) if weak else "nowhere in this list")
        + "."
    )
    for source, group in source_groups(methods):
        lines += ["", f"### {source_title(source)}", ""]
        names = [method_label(split_key(m)[1]) for m in group]  # the heading says the source
        lines += ["| condition | " + " | ".join(names) + " |"]
        lines.append("|---|" + "---:|" * len(group))
        for c in conds:
            cells = []
            for m in group:
                r = success.get((c["name"], m))
                cells.append("" if r is None else pct(r.success_rate))
            lines.append(f"| `{c['name']}` | " + " | ".join(cells) + " |")
    lines += ["", "Conditions:", ""]
    for c in conds:
        lines.append(f"- `{c['name']}`: {c['description']}")
    lines += [
        "",
        "Success rate = reached goals / cases; per-seed CIs, time to goal, collision and "
        "time-out rates are in `conditions.csv`.",
        "",
    ]
    return "\n".join(lines)


def conditions_figure(data_dir: str | Path, table: pd.DataFrame, seeds: pd.DataFrame):
    import matplotlib.pyplot as plt

    from repro.report.figures import method_color

    conds = [c["name"] for c in condition_list(data_dir)]
    groups = source_groups(sorted(table["method"].unique(), key=_method_order))
    fig, axes = plt.subplots(
        1, len(groups), figsize=(4.2 * len(groups) + 2.8, 0.32 * len(conds) + 1.8),
        sharey=True, squeeze=False, layout="constrained",
    )  # fmt: skip
    for ax, (source, methods) in zip(axes[0], groups, strict=True):
        width = 0.8 / max(1, len(methods))
        for j, m in enumerate(methods):
            bare = split_key(m)[1]
            color = (
                "black" if m == "heading_rule" else "0.5" if m in BASELINES else method_color(bare)
            )
            marker = "s" if m in BASELINES else "o"
            for i, c in enumerate(conds):
                y = i + (j - (len(methods) - 1) / 2) * width
                sel = table[(table["condition"] == c) & (table["method"] == m)]
                if sel.empty:
                    continue
                s = seeds[(seeds["condition"] == c) & (seeds["method"] == m)]
                ax.scatter(s["success_rate"], [y] * len(s), s=8, color=color, alpha=0.45, lw=0)
                ax.scatter(
                    sel["success_rate"], [y], s=36, color=color, marker=marker,
                    label=method_label(bare) if i == 0 else None, edgecolor="white", lw=0.5,
                )  # fmt: skip
        ax.set_yticks(range(len(conds)), conds, fontsize=8)
        ax.set_xlim(-0.03, 1.03)
        ax.axvline(WEAK_RULE, color="0.8", lw=0.8, ls="--", zorder=0)
        ax.set_xlabel("success rate (dots: seeds, marker: mean)", fontsize=8)
        ax.set_title(source_title(source).replace("`", ""), fontsize=9)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), fontsize=7, ncol=2)
    axes[0][0].invert_yaxis()
    fig.suptitle("Conditions sweep (evaluation only): success rate per condition, 100 fixed cases",
                 fontsize=10)  # fmt: skip
    return fig
