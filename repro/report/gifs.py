"""The README's animations: which evaluation case each GIF shows, and its caption.

``make gifs`` records evaluation case ``CASE`` of seed ``SEED`` of each paper method at
checkpoint ``CHECKPOINT`` (``repro record``) into ``figures/gifs/<method>.gif``. The caption,
``figures/gifs/captions.md``, is written by ``make figures`` from the same run's committed
evaluation row, so that it says what the evaluation measured; a test checks each GIF
against that row and against the checkpoint it was recorded from.
"""

from __future__ import annotations

from repro.report.data import Dataset
from repro.schema import CONTROL_TIMESTEP, PAPER_METHODS, method_label

METHODS = PAPER_METHODS
SEED = 0
CASE = 0
CHECKPOINT = 3000
CAPTIONS = "captions.md"
GIF_WIDTH = 270  # px in the README: three side by side


def gif_name(method: str) -> str:
    return f"{method}.gif"


def case_rows(ds: Dataset) -> dict:
    """Each method's evaluation row of the recorded case, where the data has it."""
    rows = {}
    for method in METHODS:
        for run in ds.runs_of(method):
            ev = run.evals.get(CHECKPOINT) if run.seed == SEED else None
            if ev is not None and (ev["case"] == CASE).any():
                rows[method] = ev[ev["case"] == CASE].iloc[0]
    return rows


def outcome(row) -> str:
    """What the case ended in, as the evaluation recorded it."""
    steps = int(row["steps"])
    if row["success"] == 1:
        return f"reaches the goal in {steps} steps ({steps * CONTROL_TIMESTEP:.1f} s)"
    if row["collided"] == 1:
        return f"collides after {steps} steps"
    return f"times out after {steps} steps"


def captions_markdown(rows: dict, directory: str = "figures/gifs") -> str:
    """The README's GIF table: one column per method, its outcome as the heading."""
    first = next(iter(rows.values()))
    heads = "".join(f"<th>{method_label(m)}: {outcome(r)}</th>\n" for m, r in rows.items())
    cells = "".join(
        f'<td><img src="{directory}/{gif_name(m)}" width="{GIF_WIDTH}" '
        f'alt="{method_label(m)}, evaluation case {CASE}"></td>\n'
        for m in rows
    )
    return (
        f"Evaluation case {CASE} after {CHECKPOINT} training episodes (seed {SEED}, the "
        "committed checkpoints; `make gifs` redraws them). The robot starts at the origin "
        f"facing +x (right); the goal is at ({first['goal_x']:+.2f}, {first['goal_y']:+.2f}), "
        f"{first['goal_distance_m']:.2f} m away. The greedy policy acts exactly as in the "
        "evaluation; one frame per 0.2 s step, in real time, the last frame held.\n\n"
        f"<table>\n<tr>\n{heads}</tr>\n<tr>\n{cells}</tr>\n</table>\n"
    )
