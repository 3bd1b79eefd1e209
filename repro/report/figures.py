"""Figures: Fig. 6 (total reward), Fig. 7 (max Q), success rate vs episodes, trajectories.

Curves are per seed (thin) plus the mean over seeds (thick) with a 95% Student-t band over
seeds, computed per episode on the smoothed per-seed curves.
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless, and the only backend whose output we make deterministic

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402
from scipy import stats as sps  # noqa: E402

from repro.artifacts import atomic_write_bytes  # noqa: E402
from repro.report.data import Dataset  # noqa: E402
from repro.schema import (  # noqa: E402
    ABLATION_METHODS,
    ARENA_HALF_WIDTH,
    FIGURE_PANEL_ORDER,
    OBSTACLE_POSITIONS,
    OBSTACLE_RADIUS,
    PAPER_METHODS,
    REFERENCE_RULES,
    START_POSE,
    TASK_DEFAULTS,
    method_label,
)

TRAJECTORY_CASES = 20
GOAL_RADIUS = TASK_DEFAULTS["goal_radius"]
MAX_WINDOW = 50

_COLORS = {"dqn": "tab:blue", "dqn_gru": "tab:orange", "dqn_gru_skip": "tab:green"}
CLEARANCE_RULE_COLOR = "tab:brown"  # the clearance rule's lines, in every figure


def method_color(method: str) -> str:
    if method in _COLORS:
        return _COLORS[method]
    return f"C{3 + (sum(map(ord, method)) % 7)}"


def panel_methods(ds: Dataset) -> list[str]:
    """Fig. 6/7 panels: the paper's layout, then methods that are neither paper methods nor
    ablations (the ablations get figures of their own)."""
    others = [m for m in ds.methods if m not in FIGURE_PANEL_ORDER + ABLATION_METHODS]
    return list(FIGURE_PANEL_ORDER) + others


def ablation_methods(ds: Dataset) -> list[str]:
    return [m for m in ABLATION_METHODS if m in ds.methods]


def smoothing_window(n_episodes: int) -> int:
    """50 episodes, shrinking to a twentieth of the run for short runs (at least 1)."""
    return max(1, min(MAX_WINDOW, n_episodes // 20))


def save_figure(fig, path: Path) -> None:
    """Render to memory and write atomically; metadata without timestamps/versions so the
    bytes depend only on the data."""
    fmt = path.suffix.lstrip(".")
    meta = {"Software": None} if fmt == "png" else {"CreationDate": None}
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=120, metadata=meta)
    atomic_write_bytes(path, buf.getvalue())


def write_figure(build, *paths: Path) -> list[Path]:
    """``build()``'s figure saved to each of ``paths`` (``save_figure``), then closed."""
    fig = build()
    try:
        for path in paths:
            save_figure(fig, path)
    finally:
        plt.close(fig)
    return list(paths)


def seed_matrix(ds: Dataset, method: str, column: str) -> pd.DataFrame:
    """episode x seed table of ``column`` (NaN where a seed has no such episode)."""
    cols = {}
    for run in ds.runs_of(method):
        if run.episodes is not None and len(run.episodes):
            cols[run.seed] = run.episodes.set_index("episode")[column].astype(float)
    if not cols:
        return pd.DataFrame()
    return pd.DataFrame(cols).sort_index()


def smooth(matrix: pd.DataFrame, window: int) -> pd.DataFrame:
    """Trailing moving average per seed; episodes a seed did not run stay NaN."""
    out = matrix.rolling(window, min_periods=1).mean()
    return out.where(matrix.notna())


def mean_band(matrix: pd.DataFrame, confidence: float = 0.95):
    """Per-row mean over seeds and a Student-t interval (NaN where fewer than 2 seeds)."""
    v = matrix.to_numpy(dtype=float)
    n = np.isfinite(v).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, np.nansum(v, axis=1) / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(v), v - mean[:, None], 0.0)
        sd = np.sqrt((dev**2).sum(axis=1) / (n - 1))
        tq = sps.t.ppf(0.5 + confidence / 2, np.maximum(n - 1, 1))
        half = np.where(n >= 2, tq * sd / np.sqrt(n), np.nan)
    return mean, mean - half, mean + half, n


def titled(title: str, regime: str | None) -> str:
    """``title`` with the training regime it shows (every regime draws the same figures, so
    the file alone must say which one it is)."""
    return title if regime is None else f"{title} — {regime}"


TITLE_CHARS_PER_INCH = 11  # of a 10-pt title: wider lines would run past the figure's edges


def wrapped(text: str, width_in: float) -> str:
    """``text`` with each line wrapped to fit a figure ``width_in`` inches wide."""
    width = max(20, int(TITLE_CHARS_PER_INCH * width_in))
    return "\n".join(textwrap.fill(line, width) for line in text.split("\n"))


def curve_figure(
    ds: Dataset, column: str, ylabel: str, title: str, methods=None, regime: str | None = None
):
    methods = panel_methods(ds) if methods is None else methods
    n_max = max((len(r.episodes) for r in ds.runs.values() if r.episodes is not None), default=0)
    window = smoothing_window(n_max)
    fig, axes = plt.subplots(
        1,
        len(methods),
        figsize=(5.0 * len(methods), 4.0),
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    for i, (ax, method) in enumerate(zip(axes[0], methods, strict=True)):
        color = method_color(method)
        ax.set_title(f"({chr(ord('a') + i)}) {method_label(method)}", fontsize=10)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        raw = seed_matrix(ds, method, column)
        if raw.empty:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
            continue
        sm = smooth(raw, window)
        x = sm.index.to_numpy()
        for seed in sm.columns:
            ax.plot(x, sm[seed].to_numpy(), color=color, lw=0.5, alpha=0.45)
        mean, lo, hi, n = mean_band(sm)
        ax.fill_between(x, lo, hi, color=color, alpha=0.25, lw=0, label="95% t-interval over seeds")
        ax.plot(x, mean, color=color, lw=1.8, label=f"mean of {sm.shape[1]} seeds")
        ax.plot([], [], color=color, lw=0.5, alpha=0.6, label="individual seeds")
        ax.legend(loc="best", fontsize=8)
    axes[0][0].set_ylabel(f"{ylabel}\n(trailing moving average, {window} episodes)")
    fig.suptitle(
        wrapped(
            f"{titled(title, regime)}\nband: per-episode 95% Student-t interval over seeds of "
            "the smoothed curves",
            fig.get_figwidth(),
        ),
        fontsize=10,
    )
    return fig


def success_figure(
    ds: Dataset,
    table: pd.DataFrame,
    per_seed: pd.DataFrame,
    references=None,
    regime: str | None = None,
):
    """Success rate and time to goal vs training episodes: mean over seeds with 95% t-interval
    bars, per-seed dots, the paper's Table IV values (dashed, hollow markers), and the
    reference rules' values as horizontal reference lines (``references``, not learned)."""
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(11, 5.0), layout="constrained")
    for r in [] if references is None else references.itertuples(index=False):
        policy, skip = REFERENCE_RULES[r.method]
        color = "0.25" if policy == "heading_rule" else CLEARANCE_RULE_COLOR
        style = {"color": color, "lw": 1, "ls": ":" if skip != 1 else "-."}
        ax_s.axhline(100 * r.success_rate, label=method_label(r.method), **style)
        if np.isfinite(r.time_to_goal_s):
            ax_t.axhline(r.time_to_goal_s, **style)
    methods = [m for m in ds.methods if m in table["method"].values]
    span = (max(ds.checkpoints) - min(ds.checkpoints)) if ds.checkpoints else 0
    step = 0.012 * span if span else 0.05  # spread methods so bars do not overlap
    for j, method in enumerate(methods):
        color = method_color(method)
        off = (j - (len(methods) - 1) / 2) * step
        rows = table[table["method"] == method]
        ps = per_seed[per_seed["method"] == method] if len(per_seed) else per_seed
        for ax, col, scale, lo, hi, paper in (
            (
                ax_s,
                "success_rate",
                100.0,
                "success_rate_ci_low",
                "success_rate_ci_high",
                "paper_success_rate",
            ),
            (
                ax_t,
                "time_to_goal_s",
                1.0,
                "time_to_goal_ci_low",
                "time_to_goal_ci_high",
                "paper_time_to_goal_s",
            ),
        ):
            x = rows["episodes"].to_numpy(dtype=float) + off
            y = rows[col].to_numpy(dtype=float) * scale
            yerr = np.vstack(
                [
                    y - rows[lo].to_numpy(dtype=float) * scale,
                    rows[hi].to_numpy(dtype=float) * scale - y,
                ]
            )
            yerr = np.nan_to_num(yerr, nan=0.0)
            ax.errorbar(
                x,
                y,
                yerr=yerr,
                color=color,
                marker="o",
                capsize=3,
                lw=1.5,
                label=f"{method_label(method)} (ours)",
            )
            if len(ps):
                # Seeds: solid dots with a white rim, visible on top of the mean's line.
                ax.scatter(
                    ps["episodes"].to_numpy(dtype=float) + off,
                    ps[col].to_numpy(dtype=float) * scale,
                    s=16,
                    color=color,
                    alpha=0.75,
                    edgecolor="white",
                    lw=0.4,
                    zorder=3,
                )
            py = rows[paper].to_numpy(dtype=float) * scale
            if np.isfinite(py).any():
                ax.plot(
                    rows["episodes"],
                    py,
                    ls="--",
                    marker="s",
                    mfc="none",
                    color=color,
                    lw=1,
                    alpha=0.8,
                    label=f"{method_label(method)} (paper)",
                )
    ax_s.set_ylabel("evaluation success rate (%)")
    ax_s.set_ylim(-2, 102)
    ax_t.set_ylabel("time to goal over successful cases (s)")
    for ax, t in ((ax_s, "(a) success rate"), (ax_t, "(b) time to goal")):
        ax.set_xlabel("training episodes")
        if len(ds.checkpoints) <= 8:  # one tick per checkpoint while the labels fit
            ax.set_xticks(ds.checkpoints)
        ax.grid(alpha=0.3)
        ax.set_title(t, fontsize=10)
    # Below the axes, so that no entry hides a curve (the paper's dashed lines sit anywhere).
    handles, labels = ax_s.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=7)
    fig.suptitle(
        titled("Evaluation after training", regime)
        + ": mean over seeds with 95% t-interval over seeds (bars), seeds (dots)",
        fontsize=10,
    )
    return fig


def _pick_paths(ds: Dataset, method: str, checkpoint: int | None):
    """Lowest seed with paths at ``checkpoint``, else that seed's latest checkpoint with paths."""
    runs = ds.runs_of(method)
    for run in runs:
        if checkpoint in run.path_files:
            return run, checkpoint
    for run in runs:
        if run.path_files:
            return run, max(run.path_files)
    return None, None


def _draw_obstacles(ax, stages: set[int]) -> list:
    """The cylinders of stage 2 (static) or 3 (circling the origin: drawn where every case
    starts them, with the band they sweep); legend handles of what was drawn."""
    if not stages - {1}:
        return []
    for x, y in OBSTACLE_POSITIONS:
        ax.add_patch(Circle((x, y), OBSTACLE_RADIUS, color="0.55", zorder=3))
    handles = [Line2D([], [], ls="", marker="o", ms=9, color="0.55", label="cylinder (start)")]
    if 3 in stages:
        ring = float(np.hypot(*OBSTACLE_POSITIONS[0]))
        for r in (ring - OBSTACLE_RADIUS, ring + OBSTACLE_RADIUS):
            ax.add_patch(Circle((0, 0), r, fill=False, ls=":", lw=1, color="0.4", zorder=2))
        handles.append(Line2D([], [], ls=":", color="0.4", label="band the cylinders sweep"))
    return handles


def trajectory_figure(ds: Dataset, regime: str | None = None):
    methods = [m for m in panel_methods(ds) if m in ds.methods or m in PAPER_METHODS]
    last = max(ds.checkpoints) if ds.checkpoints else None
    stages = ds.stages
    obstacle_handles = []
    fig, axes = plt.subplots(
        1, len(methods), figsize=(4.6 * len(methods), 5.6), squeeze=False, layout="constrained"
    )
    colors = {"success": "tab:green", "collision": "tab:red", "failed, no collision": "tab:orange"}
    for i, (ax, method) in enumerate(zip(axes[0], methods, strict=True)):
        ax.add_patch(
            Rectangle(
                (-ARENA_HALF_WIDTH, -ARENA_HALF_WIDTH),
                2 * ARENA_HALF_WIDTH,
                2 * ARENA_HALF_WIDTH,
                fill=False,
                lw=2,
                color="0.2",
            )
        )
        ax.set_xlim(-ARENA_HALF_WIDTH - 0.15, ARENA_HALF_WIDTH + 0.15)
        ax.set_ylim(-ARENA_HALF_WIDTH - 0.15, ARENA_HALF_WIDTH + 0.15)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        label = f"({chr(ord('a') + i)}) {method_label(method)}"
        run, ckpt = _pick_paths(ds, method, last)
        ax.plot(*START_POSE[:2], marker="*", ms=14, color="black", zorder=5)
        obstacle_handles = _draw_obstacles(ax, stages)
        if run is None:
            ax.set_title(f"{label}\nno evaluation paths", fontsize=9)
            continue
        paths = run.paths(ckpt)
        ev = run.evals.get(ckpt)
        cases = sorted(paths["case"].unique())[:TRAJECTORY_CASES]
        info = ev.set_index("case") if ev is not None else None
        n_ok = 0
        for case, g in paths[paths["case"].isin(cases)].groupby("case", sort=True):
            g = g.sort_values("step")
            kind = "failed, no collision"
            if info is not None and case in info.index:
                row = info.loc[case]
                kind = (
                    "success"
                    if row["success"] == 1
                    else "collision"
                    if row["collided"] == 1
                    else "failed, no collision"
                )
                # The goal counts as reached within its radius: a successful path ends
                # on this circle, not at the marker.
                ax.add_patch(
                    Circle(
                        (row["goal_x"], row["goal_y"]),
                        GOAL_RADIUS,
                        fill=False,
                        lw=0.8,
                        ls="--",
                        color=colors[kind],
                        zorder=4,
                    )
                )
                ax.plot(
                    row["goal_x"],
                    row["goal_y"],
                    marker="X",
                    ms=6,
                    color=colors[kind],
                    mec="black",
                    mew=0.5,
                    zorder=4,
                )
            n_ok += kind == "success"
            ax.plot(g["x"], g["y"], color=colors[kind], lw=1.0, alpha=0.8)
        ckpt_note = "" if ckpt == last else " (latest available)"
        ax.set_title(
            f"{label}\nseed {run.seed}, after {ckpt} episodes{ckpt_note}: "
            f"{n_ok}/{len(cases)} reached",
            fontsize=9,
        )
    handles = [Line2D([], [], color=c, lw=1.5, label=k) for k, c in colors.items()]
    handles += [
        Line2D([], [], ls="", marker="X", color="0.5", mec="black", label="goal"),
        Line2D([], [], ls="--", lw=0.8, color="0.5", label=f"goal radius ({GOAL_RADIUS:g} m)"),
        Line2D([], [], ls="", marker="*", ms=12, color="black", label="start (0, 0)"),
        *obstacle_handles,
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8)
    fig.suptitle(
        titled(
            f"Evaluation trajectories (first {TRAJECTORY_CASES} cases, arena walls at "
            f"±{ARENA_HALF_WIDTH} m)",
            regime,
        ),
        fontsize=10,
    )
    return fig


# Every figure is written as a PNG (to look at) and a vector PDF (to print or zoom).
FORMATS = ("png", "pdf")


def figure_paths(directory: Path, name: str) -> list[Path]:
    return [Path(directory) / f"{name}.{fmt}" for fmt in FORMATS]


def make_figures(
    ds: Dataset,
    table: pd.DataFrame,
    per_seed: pd.DataFrame,
    figures_dir: Path,
    references=None,
    regime: str | None = None,
) -> list[Path]:
    """The grid's figures; ``regime`` (a title such as "paper's loop, stage 3") goes into
    every title."""
    maxq = "max Q (mean over the episode's steps)"
    jobs = [
        (
            "fig6_total_reward",
            lambda: curve_figure(
                ds, "total_reward", "total reward", "Fig. 6: total reward per episode", None, regime
            ),
        ),
        (
            "fig7_max_q",
            lambda: curve_figure(
                ds, "mean_max_q", maxq, "Fig. 7: max Q-value per episode", None, regime
            ),
        ),
        ("success_rate", lambda: success_figure(ds, table, per_seed, references, regime)),
        ("trajectories", lambda: trajectory_figure(ds, regime)),
    ]
    ablations = ablation_methods(ds)
    if ablations:  # their own figures, so that Fig. 6/7 keep the paper's layout
        for name, column, ylabel, fig in (
            ("fig6_total_reward", "total_reward", "total reward", "Fig. 6"),
            ("fig7_max_q", "mean_max_q", maxq, "Fig. 7"),
        ):
            title = f"Ablations, not in the paper: {ylabel} per episode, as in {fig}"
            jobs.append(
                (
                    f"{name}_ablations",
                    lambda c=column, y=ylabel, t=title: curve_figure(
                        ds, c, y, t, ablations, regime
                    ),
                )
            )
    written: list[Path] = []
    for name, build in jobs:
        written += write_figure(build, *figure_paths(figures_dir, name))
    return written


__all__ = [
    "curve_figure",
    "figure_paths",
    "make_figures",
    "mean_band",
    "smooth",
    "smoothing_window",
    "success_figure",
    "trajectory_figure",
]
