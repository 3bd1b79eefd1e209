"""Supplementary skip sweep: rows from the main grid and the sweep directories, refusal of
runs that differ in more than the skip, statistics against hand/scipy computation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps
from test_report import write_run

from repro.artifacts import CorruptFileError, write_manifest
from repro.config import make_run_config
from repro.report import load, make_all
from repro.report.sweep import sweep_per_seed, sweep_table

CKPT = 500
SEEDS = (0, 1, 2)


def _run(runs_dir: Path, method: str, seed: int, skip: int | None = None, **agent) -> None:
    run_dir = runs_dir / method / f"seed{seed}"
    write_run(run_dir, method, seed, episodes=40, checkpoints=(CKPT,), manifest=False)
    config = json.loads(make_run_config(method, episodes=CKPT, checkpoints=(CKPT,)).to_json())
    if skip is not None:
        config["agent"]["action_skip"] = skip
    config["agent"].update(agent)
    files = ["episodes.csv", f"eval_{CKPT}.csv", f"paths_{CKPT}.csv"]
    write_manifest(run_dir, files, method=method, seed=seed, status="finished", config=config)


def _grid(root: Path, methods, seeds=SEEDS) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    grid = {"methods": list(methods), "seeds": list(seeds), "checkpoints": [CKPT]}
    (root / "grid.json").write_text(json.dumps(grid))
    return root / "runs"


@pytest.fixture
def data(tmp_path):
    main = _grid(tmp_path / "data", ["dqn_gru", "dqn_gru_skip"])
    for s in SEEDS:
        _run(main, "dqn_gru", s)
        _run(main, "dqn_gru_skip", s)
    sweep = _grid(tmp_path / "data/supplementary/skip_sweep/skip2", ["dqn_gru_skip"])
    for s in SEEDS:
        _run(sweep, "dqn_gru_skip", s, skip=2)
    return tmp_path / "data"


def _times(method: str) -> np.ndarray:
    # write_run: seed s solves its first n cases, case i taking 5 + s + 0.1 i seconds
    import test_report

    out = []
    for s in SEEDS:
        n_ok = int(round(20 * test_report.BASE[method])) - s % 3
        out.append(np.mean(5.0 + s + 0.1 * np.arange(n_ok)))
    return np.array(out)


def test_rows_and_statistics_match_hand_computation(data):
    per_seed, warnings = sweep_per_seed(load(data), CKPT)
    assert warnings == []
    assert sorted(set(per_seed["action_skip"])) == [1, 2, 10]
    table = sweep_table(per_seed, CKPT).set_index("action_skip")
    assert table.loc[1, "source"] == "main grid"
    assert table.loc[2, "source"] == "supplementary/skip_sweep/skip2"
    assert table.loc[10, "seconds_held"] == pytest.approx(10 * 0.2)
    base = _times("dqn_gru")
    # skip 2 runs are written by write_run as "dqn_gru_skip": the same synthetic numbers
    other = _times("dqn_gru_skip")
    assert table.loc[1, "time_to_goal_s"] == pytest.approx(base.mean())
    assert table.loc[2, "time_to_goal_s"] == pytest.approx(other.mean())
    ref = sps.ttest_ind(other, base, equal_var=False)
    assert table.loc[2, "time_vs_skip1_t"] == pytest.approx(ref.statistic)
    # Holm over the two rows tested against skip 1 (skip 2 and 10 have equal p here)
    assert table.loc[2, "time_vs_skip1_p_holm"] == pytest.approx(min(1.0, 2 * ref.pvalue))
    assert np.isnan(table.loc[1, "time_vs_skip1_p_holm"])
    assert table.loc[1, "seeds"] == 3


def test_a_run_that_differs_in_more_than_the_skip_is_refused(data):
    sweep = data / "supplementary/skip_sweep/skip5/runs"
    _grid(sweep.parent, ["dqn_gru_skip"], seeds=(0,))
    _run(sweep, "dqn_gru_skip", 0, skip=5, gamma=0.9)
    with pytest.raises(CorruptFileError, match="skip5.*more than agent.action_skip"):
        sweep_per_seed(load(data), CKPT)


def test_a_duplicate_skip_and_seed_is_refused(data):
    sweep = data / "supplementary/skip_sweep/again/runs"
    _grid(sweep.parent, ["dqn_gru_skip"], seeds=(1,))
    _run(sweep, "dqn_gru_skip", 1, skip=2)
    with pytest.raises(CorruptFileError, match="skip 2, seed 1 appears twice"):
        sweep_per_seed(load(data), CKPT)


def test_make_all_writes_the_sweep_only_when_there_is_one(data, tmp_path):
    make_all(data, tmp_path / "f", tmp_path / "t")
    md = (tmp_path / "t" / "skip_sweep.md").read_text()
    assert md.startswith("# Supplementary: action-skip length")
    assert "| 2 | 0.4 | 3 |" in md
    assert (tmp_path / "t" / "skip_sweep.csv").read_text().startswith("action_skip,")
    # Unfinished sweep runs are named in a warning and left out
    sweep = data / "supplementary/skip_sweep/skip5/runs"
    _grid(sweep.parent, ["dqn_gru_skip"], seeds=(0,))
    write_run(sweep / "dqn_gru_skip" / "seed0", "dqn_gru_skip", 0, 10, (CKPT,), manifest=False)
    warnings = make_all(data, tmp_path / "f2", tmp_path / "t2")
    assert any("skip5" in w and "unfinished" in w for w in warnings), warnings
    assert "| 5 |" not in (tmp_path / "t2" / "skip_sweep.md").read_text()
    # No sweep directory: no sweep table
    import shutil

    shutil.rmtree(data / "supplementary")
    make_all(data, tmp_path / "f3", tmp_path / "t3")
    assert not (tmp_path / "t3" / "skip_sweep.md").exists()


def test_holm_over_distinct_skips_follows_the_p_value_order_not_the_skip_order():
    import pandas as pd

    base = [10.0, 10.5, 11.0, 10.2, 10.8]
    times = {  # p-values: skip 5 smallest, then skip 10, then skip 2 (not the skip order)
        1: base,
        2: [10.3, 10.9, 11.4, 10.1, 11.0],
        5: [14.0, 15.0, 13.5, 14.2, 16.0],
        10: [11.5, 12.0, 11.2, 12.4, 11.9],
    }
    per_seed = pd.DataFrame(
        [
            {
                "action_skip": k,
                "seed": s,
                "success_rate": 0.9,
                "time_to_goal_s": t,
                "source": "synthetic",
            }
            for k, ts in times.items()
            for s, t in enumerate(ts)
        ]
    )
    table = sweep_table(per_seed, CKPT).set_index("action_skip")

    def welch_by_hand(a, b):
        a, b = np.asarray(a), np.asarray(b)
        va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
        t = (a.mean() - b.mean()) / np.sqrt(va + vb)
        df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
        return t, 2 * sps.t.sf(abs(t), df)

    t = {k: welch_by_hand(times[k], base) for k in (2, 5, 10)}
    p2, p5, p10 = t[2][1], t[5][1], t[10][1]
    assert p5 < p10 < p2
    # Holm by hand, smallest first: x3, x2 (running max), x1 (running max), capped at 1
    h5 = min(1.0, 3 * p5)
    h10 = min(1.0, max(3 * p5, 2 * p10))
    h2 = min(1.0, max(3 * p5, 2 * p10, p2))
    for k, expected in ((5, h5), (10, h10), (2, h2)):
        assert table.loc[k, "time_vs_skip1_t"] == pytest.approx(t[k][0], rel=1e-9)
        assert table.loc[k, "time_vs_skip1_p_holm"] == pytest.approx(expected, rel=1e-9)
        a, b = np.asarray(times[k]), np.asarray(base)
        pooled = np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2)  # equal group sizes
        d = (a.mean() - b.mean()) / pooled
        assert table.loc[k, "time_vs_skip1_cohens_d"] == pytest.approx(d, rel=1e-9)
    assert np.isnan(table.loc[1, "time_vs_skip1_p_holm"])


def test_the_sweep_is_compared_where_every_sweep_directory_ends(tmp_path):
    from repro.report.sweep import CHECKPOINT, sweep_checkpoint

    assert sweep_checkpoint(tmp_path) == CHECKPOINT  # no sweep
    for name, ckpts in (("skip2", [500, 1000]), ("skip5", [1000])):
        d = tmp_path / "supplementary" / "skip_sweep" / name
        d.mkdir(parents=True)
        (d / "grid.json").write_text(json.dumps({"checkpoints": ckpts}))
    assert sweep_checkpoint(tmp_path) == 1000
    (tmp_path / "supplementary/skip_sweep/skip7").mkdir()
    (tmp_path / "supplementary/skip_sweep/skip7/grid.json").write_text('{"checkpoints": [500]}')
    assert sweep_checkpoint(tmp_path) == 500
