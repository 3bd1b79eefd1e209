"""The conditions sweep's report: ``conditions.csv``/``.md`` and ``figures/conditions.png``.

Reads ``<data>/conditions/`` (written by ``repro.conditions``: one evaluation CSV per policy
and condition, and ``conditions.json``, the fixed list in order). Per (condition, method,
checkpoint): the mean over seeds of the per-seed success rate with a 95% t-interval over
seeds, the mean time to goal of the successful cases, and the collision and time-out rates.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from repro import layout
from repro.artifacts import CorruptFileError, read_json
from repro.report import stats
from repro.report.data import read_csv_checked
from repro.report.tables import csv_text, fmt_value
from repro.schema import (
    EVAL_COLUMNS,
    REFERENCE_RULES,
    method_label,
    method_sort_key,
    summarize_evaluation,
)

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
BASELINES = tuple(REFERENCE_RULES)  # the reference policies, not learned
WEAK_RULE = 0.8  # "the heading rule falls below 80% success"


def reference_rows(data_dir: str | Path, condition: str) -> pd.DataFrame:
    """The reference rules' rows of ``condition`` (e.g. ``ideal``, the Table IV protocol), for
    Table IV's reference rows; empty when the sweep has not been run."""
    if not has_conditions(data_dir):
        return pd.DataFrame(columns=COLUMNS)
    seeds = per_seed(data_dir, only=condition)
    if seeds.empty:
        return pd.DataFrame(columns=COLUMNS)
    seeds = seeds[seeds["method"].isin(BASELINES)]
    return conditions_table(data_dir, seeds)


def has_conditions(data_dir: str | Path) -> bool:
    return layout.conditions_list_path(data_dir).exists()


def condition_list(data_dir: str | Path) -> list[dict]:
    path = layout.conditions_list_path(data_dir)
    try:
        found = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as e:
        raise CorruptFileError(f"{path}: unreadable ({e})") from e
    named = isinstance(found, list) and all(
        isinstance(c, dict) and isinstance(c.get("name"), str) for c in found
    )
    if not named:
        raise CorruptFileError(f"{path}: not a list of conditions (objects with a name)")
    return found


def method_key(source: str, method: str) -> str:
    """The table's method name: the default grid's and the baselines' as they are, runs of
    another training regime as ``<source>/<method>``."""
    return method if source in (layout.MAIN_SOURCE, layout.BASELINES) else f"{source}/{method}"


def split_key(method: str) -> tuple[str, str]:
    """``method_key``'s inverse: (source, bare method name)."""
    source, _, bare = method.rpartition("/")
    return source or (layout.BASELINES if bare in BASELINES else layout.MAIN_SOURCE), bare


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
    rows = []
    for cond in condition_list(data_dir):
        if only is not None and cond["name"] != only:
            continue
        root = layout.condition_dir(data_dir, cond["name"])
        for f in sorted(root.glob("*/*/seed*/eval_*.csv")):
            _check_against_spec(f)
            ev = read_csv_checked(f, EVAL_COLUMNS)
            seed_dir, method_dir, source_dir = f.parent, f.parent.parent, f.parent.parent.parent
            rows.append(
                {
                    "condition": cond["name"],
                    "method": method_key(source_dir.name, method_dir.name),
                    "seed": layout.parse_seed_dir(seed_dir.name),
                    "checkpoint": layout.parse_checkpoint_file(f.name)[1],
                }
                | summarize_evaluation(ev)
            )
    return pd.DataFrame(rows, columns=PER_SEED_COLUMNS)  # columns even with no evaluation yet


def _check_against_spec(csv: Path) -> None:
    """A cached evaluation is used only if it is the file its spec describes (one without a
    spec, a kill between its two writes, is as computed: the sweep writes the CSV first)."""
    from repro.conditions import csv_problem

    meta = csv.with_suffix(".json")
    if not meta.exists():
        return
    try:
        spec = read_json(meta, "spec")
    except CorruptFileError as e:
        raise CorruptFileError(f"{e}; rerun repro conditions") from e
    if not isinstance(spec, dict):
        raise CorruptFileError(f"{meta}: not a spec object; rerun repro conditions")
    if problem := csv_problem(csv, spec):
        raise CorruptFileError(f"{csv}: {problem}; rerun repro conditions")


def source_groups(methods: list[str]) -> list[tuple[str, list[str]]]:
    """The table's methods by training source (``runs``, ``ros_gazebo/runs``, ...), in
    order, each group led by the reference rules (shown with every source)."""
    rules = [m for m in methods if m in BASELINES]
    sources = dict.fromkeys(split_key(m)[0] for m in methods if m not in rules)
    if not sources:
        return [(layout.BASELINES, rules)] if rules else []
    return [(src, rules + [m for m in methods if split_key(m)[0] == src]) for src in sources]


def source_title(source: str) -> str:
    if source == layout.BASELINES:
        return "The reference rules (not learned)"
    where = "the ideal task, stage 1" if source == layout.MAIN_SOURCE else f"`{source}`"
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
                            stats.t_interval(sr, bounds=stats.RATE_BOUNDS),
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
    return fmt_value(100 * x, ".0f", "%", missing="-")


def conditions_markdown(data_dir: str | Path, table: pd.DataFrame) -> str:
    conds = condition_list(data_dir)
    methods = sorted(table["method"].unique(), key=_method_order) if len(table) else []
    success = {(r.condition, r.method): r for r in table.itertuples()}
    lines = [
        "# Conditions sweep: success rate per evaluation condition (evaluation only)",
        "",
        "Every policy is evaluated on the Table IV cases (100 fixed goals from the evaluation "
        "seed; random start poses only where named) under each condition; trained runs at their "
        "last checkpoint, mean over seeds (each reference rule is one deterministic policy: the "
        "heading rule ignores the LiDAR, the clearance rule adds a LiDAR check). The "
        "list of conditions was fixed before any result in the ROS-Gazebo profile was seen. "
        "`make conditions` writes this file.",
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


# What each leave-one-out condition switches back to the ideal task (readable row labels).
_ELEMENT_WORDS = {
    "latency": "compute latency",
    "latency_jitter": "latency jitter",
    "beam_layout": "Gazebo's beam layout",
    "near_range": "no return below 0.12 m",
    "collision_rule": "ROBOTIS's collision rule",
    "wheel_acceleration": "wheel acceleration limit",
    "odometry": "30 Hz rounded odometry",
    "stop_on_goal": "stop after each goal",
}


def condition_label(name: str) -> str:
    """A condition's name as a reader says it (``ros_gazebo_without_beam_layout`` -> "paper's
    loop except Gazebo's beam layout"); an unknown name stays as it is."""
    loops = {"ideal": "ideal task", "ros_gazebo": "paper's loop"}
    if name in loops:
        return loops[name] + (" (C = 0.15 ± 0.05 s)" if name == "ros_gazebo" else "")
    if name == "ideal_random_start":
        return "ideal task, random start poses"
    if m := re.fullmatch(r"ros_gazebo_C([0-9.]+)", name):
        return f"paper's loop, C = {m.group(1)} s, no jitter"
    if (m := re.fullmatch(r"ros_gazebo_without_(\w+)", name)) and m.group(1) in _ELEMENT_WORDS:
        return f"paper's loop except {_ELEMENT_WORDS[m.group(1)]}"
    if (regime := layout.parse_regime(name)) and regime[1] != 1:
        profile, stage = regime
        cylinders = "static" if stage == 2 else "moving"
        return f"{loops[profile]}, stage {stage} ({cylinders} cylinders)"
    return name


def _policy_style(method: str) -> dict:
    """Colour and marker: the reference rules in black (skip 1) or grey (skip 10), squares for
    the heading rule and diamonds for the clearance rule; runs in their method's colour (the
    same method has the same colour in every panel)."""
    from repro.report.figures import method_color

    bare = split_key(method)[1]
    if method in BASELINES:
        policy, skip = REFERENCE_RULES[method]
        marker = "s" if policy == "heading_rule" else "D"
        return {"color": "black" if skip == 1 else "0.55", "marker": marker}
    return {"color": method_color(bare), "marker": "o"}


def conditions_figure(data_dir: str | Path, table: pd.DataFrame):
    """One panel per training regime, one row per condition: each policy's mean success rate
    over seeds (marker) with its 95% t-interval over seeds (bar); one legend for all."""
    import matplotlib.pyplot as plt

    conds = [c["name"] for c in condition_list(data_dir)]
    groups = source_groups(sorted(table["method"].unique(), key=_method_order))
    fig, axes = plt.subplots(
        1, len(groups), figsize=(3.6 * len(groups) + 2.6, 0.42 * len(conds) + 2.4),
        sharey=True, squeeze=False, layout="constrained",
    )  # fmt: skip
    legend = {}
    for ax, (source, methods) in zip(axes[0], groups, strict=True):
        width = 0.8 / max(1, len(methods))
        for j, m in enumerate(methods):
            style = _policy_style(m)
            rows = table[table["method"] == m].set_index("condition")
            at = [i for i, c in enumerate(conds) if c in rows.index]
            if not at:
                continue
            r = rows.loc[[conds[i] for i in at]]
            y = np.array(at) + (j - (len(methods) - 1) / 2) * width
            x = r["success_rate"].to_numpy(dtype=float)
            err = np.nan_to_num(
                np.vstack([x - r["success_rate_ci_low"], r["success_rate_ci_high"] - x]), nan=0.0
            )
            h = ax.errorbar(
                x, y, xerr=err, ls="none", elinewidth=1, capsize=0, ms=4.5,
                mec="white", mew=0.4, **style,
            )  # fmt: skip
            legend.setdefault(method_label(split_key(m)[1]), h)
        ax.set_yticks(range(len(conds)), [condition_label(c) for c in conds], fontsize=8)
        for i in range(1, len(conds)):  # rows apart, so each policy's row reads as one
            ax.axhline(i - 0.5, color="0.92", lw=0.6, zorder=0)
        ax.set_xlim(-0.03, 1.03)
        ax.axvline(WEAK_RULE, color="0.6", lw=0.8, ls="--", zorder=0)
        ax.set_xlabel("evaluation success rate", fontsize=8)
        name = layout.regime_name() if source == layout.MAIN_SOURCE else source
        ax.set_title(f"trained in the {layout.regime_title(name)}", fontsize=9)
    axes[0][0].set_ylim(len(conds) - 0.5, -0.5)  # the first condition on top
    fig.legend(legend.values(), legend.keys(), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle(
        "Conditions sweep (evaluation only): success rate on 100 fixed cases per condition; "
        "trained runs at their last checkpoint\n"
        "marker: mean over seeds, bar: 95% t-interval over seeds; dashed line: "
        f"{WEAK_RULE:.0%} success, below which conditions.md counts the heading rule as failing; "
        "'except X': the paper's loop with X as in the ideal task",
        fontsize=9,
    )
    return fig


def without_skipping_cases(
    grid: layout.Grid | str | Path,
) -> dict[str, dict[tuple[int, int], pd.DataFrame]]:
    """The ``without_skipping`` family of the grid (a path: ``layout.grid_at``'s) from the
    sweep (``repro.conditions``): each skipping run at each checkpoint evaluated with skip 1,
    as {claims.without_skipping_key (method): {(seed, checkpoint): case rows}}; empty when not
    computed."""
    from repro.conditions import WITHOUT_SKIPPING
    from repro.report.claims import without_skipping_key

    if not isinstance(grid, layout.Grid):
        grid = layout.grid_at(grid)
    root, source = grid.conditions_root, grid.source
    found: dict = {}
    base = layout.conditions_source_dir(root, WITHOUT_SKIPPING.name, source)
    for f in sorted(base.glob("*/seed*/eval_*.csv")):
        _check_against_spec(f)
        key = without_skipping_key(f.parent.parent.name)
        seed = layout.parse_seed_dir(f.parent.name)
        ckpt = layout.parse_checkpoint_file(f.name)[1]
        found.setdefault(key, {})[(seed, ckpt)] = read_csv_checked(f, EVAL_COLUMNS)
    return found


def without_skipping_per_seed(cases: dict) -> pd.DataFrame:
    """``without_skipping_cases`` as per-seed rows like ``tables.per_seed_eval``'s."""
    rows = []
    for method, evals in cases.items():
        for (seed, ckpt), ev in sorted(evals.items()):
            ok = ev["success"].to_numpy(dtype=float) == 1
            times = ev["time_to_goal_s"].to_numpy(dtype=float)[ok]
            rows.append(
                {
                    "method": method,
                    "episodes": ckpt,
                    "seed": seed,
                    "cases": len(ev),
                    "successes": int(ok.sum()),
                    "success_rate": ok.mean() if len(ev) else math.nan,
                    "time_to_goal_s": float(times.mean()) if times.size else math.nan,
                }
            )
    cols = ["method", "episodes", "seed", "cases", "successes", "success_rate", "time_to_goal_s"]
    return pd.DataFrame(rows, columns=cols)


def reference_cases(data_dir: str | Path, condition: str, method: str) -> pd.DataFrame | None:
    """The case rows of the reference rule ``method`` under ``condition`` (None: not swept)."""
    f = layout.conditions_eval_path(data_dir, condition, layout.BASELINES, method, 0, 0)
    if not f.exists():
        return None
    _check_against_spec(f)
    return read_csv_checked(f, EVAL_COLUMNS)
