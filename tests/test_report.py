"""Report module: Table IV numbers, CIs, statistics, warnings, refusal of corrupt data, figures."""

from __future__ import annotations

import json
import math
import zlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from repro.artifacts import CorruptFileError, write_manifest
from repro.report import load, make_all, stats
from repro.report.figures import mean_band, smooth, smoothing_window
from repro.report.tables import TABLE_IV_COLUMNS
from repro.schema import PAPER_METHODS

METHODS = ("dqn", "dqn_gru", "dqn_gru_skip")
CHECKPOINTS = (500, 1000, 3000)
# Known success probabilities per method and checkpoint (each seed gets its own count).
BASE = {"dqn": 0.3, "dqn_gru": 0.45, "dqn_gru_skip": 0.7}
BASE |= {"dqn_nodrop": 0.35, "dqn_stack": 0.4, "dqn_skip": 0.5}  # the ablations (issue 12)


def write_run(
    run_dir: Path,
    method: str,
    seed: int,
    episodes: int,
    checkpoints=CHECKPOINTS,
    cases: int = 20,
    manifest: bool = True,
    path_steps: int = 30,
) -> None:
    """A synthetic run: success count of seed k at checkpoint c is deterministic, known."""
    run_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([zlib.crc32(method.encode()), seed])  # stable across runs
    ep = np.arange(1, episodes + 1)
    pd.DataFrame(
        {
            "episode": ep,
            "env_steps": np.cumsum(rng.integers(20, 200, episodes)),
            "sim_time_s": rng.uniform(2, 20, episodes),
            "total_reward": np.log1p(ep) * 10 * BASE[method] + rng.normal(0, 5, episodes),
            "mean_max_q": np.sqrt(ep) * BASE[method] + rng.normal(0, 0.5, episodes),
            "goals_reached": rng.integers(0, 3, episodes),
            "collided": rng.integers(0, 2, episodes),
            "epsilon": np.linspace(1, 0.05, episodes),
            "mean_loss": np.where(ep < 5, np.nan, rng.uniform(0, 1, episodes)),
        }
    ).to_csv(run_dir / "episodes.csv", index=False)
    files = ["episodes.csv"]
    for i, c in enumerate(checkpoints):
        n_ok = int(round(cases * (BASE[method] + 0.05 * i))) - seed % 3
        success = (np.arange(cases) < n_ok).astype(int)
        collided = ((success == 0) & (np.arange(cases) % 2 == 0)).astype(int)
        ang = np.linspace(0, 2 * np.pi, cases, endpoint=False)
        gx, gy = 1.5 * np.cos(ang), 1.5 * np.sin(ang)
        time = np.where(success == 1, 5.0 + seed + np.arange(cases) * 0.1, np.nan)
        pd.DataFrame(
            {
                "case": np.arange(cases),
                "goal_x": gx,
                "goal_y": gy,
                "goal_distance_m": np.hypot(gx, gy),
                "success": success,
                "collided": collided,
                "time_to_goal_s": time,
                "steps": rng.integers(10, 100, cases),
            }
        ).to_csv(run_dir / f"eval_{c}.csv", index=False)
        frac = np.linspace(0, 1, path_steps)
        pd.DataFrame(
            {
                "case": np.repeat(np.arange(cases), path_steps),
                "step": np.tile(np.arange(path_steps), cases),
                "x": np.outer(gx, frac).ravel(),
                "y": np.outer(gy, frac).ravel(),
            }
        ).to_csv(run_dir / f"paths_{c}.csv", index=False)
        files += [f"eval_{c}.csv", f"paths_{c}.csv"]
    if manifest:
        write_manifest(run_dir, files, method=method, seed=seed)


def make_data(
    root: Path, seeds=(0, 1, 2), episodes: int = 120, skip=(), unfinished=(), methods=METHODS
) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "grid.json").write_text(
        json.dumps(
            {
                "methods": list(methods),
                "seeds": list(seeds),
                "episodes": episodes,
                "checkpoints": list(CHECKPOINTS),
                "eval_episodes": 20,
            }
        )
    )
    for m in methods:
        for s in seeds:
            if (m, s) in skip:
                continue
            write_run(
                root / "runs" / m / f"seed{s}", m, s, episodes, manifest=(m, s) not in unfinished
            )
    return root


def run_all(data: Path, out: Path):
    warnings = make_all(data, out / "figures", out / "paper_tables")
    table = pd.read_csv(out / "paper_tables" / "table_iv.csv")
    return warnings, table


def expected_success(method: str, i: int, seeds, cases: int = 20) -> list[float]:
    return [(int(round(cases * (BASE[method] + 0.05 * i))) - s % 3) / cases for s in seeds]


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    root = tmp_path_factory.mktemp("full")
    data = make_data(root / "data")
    warnings, table = run_all(data, root / "out")
    return root, data, warnings, table


def test_table_columns_and_values(full):
    root, _, warnings, table = full
    assert warnings == []
    assert list(table.columns) == TABLE_IV_COLUMNS
    assert list(table["method"]) == [m for m in METHODS for _ in CHECKPOINTS]
    assert list(table["episodes"]) == list(CHECKPOINTS) * 3
    assert (table["seeds"] == 3).all()
    for m in METHODS:
        for i, c in enumerate(CHECKPOINTS):
            row = table[(table.method == m) & (table.episodes == c)].iloc[0]
            vals = expected_success(m, i, (0, 1, 2))
            assert row.success_rate == pytest.approx(np.mean(vals), abs=1e-6)
            # Time per seed: mean over its successful cases (5 + seed + 0.1 * case).
            times = [
                np.mean(5.0 + s + 0.1 * np.arange(int(round(v * 20))))
                for s, v in zip((0, 1, 2), vals, strict=True)
            ]
            assert row.time_to_goal_s == pytest.approx(np.mean(times), abs=1e-6)
            assert row.success_rate_ci_low <= row.success_rate <= row.success_rate_ci_high
            assert row.time_to_goal_ci_low <= row.time_to_goal_s <= row.time_to_goal_ci_high
            # The CI is scipy's t-interval over seeds, not a hand-made one (issue 29: the
            # percentile bootstrap covers about 85% at 5 seeds).
            low, high = sps.t.interval(0.95, len(vals) - 1, loc=np.mean(vals), scale=sps.sem(vals))
            assert row.success_rate_ci_low == pytest.approx(low, abs=1e-6)
            assert row.success_rate_ci_high == pytest.approx(high, abs=1e-6)
    r = table[(table.method == "dqn_gru_skip") & (table.episodes == 3000)].iloc[0]
    assert r.paper_success_rate == pytest.approx(0.87)
    assert r.paper_time_to_goal_s == pytest.approx(7.3)


def test_regeneration_is_byte_identical(full, tmp_path):
    root, data, _, _ = full
    first = (root / "out" / "paper_tables" / "table_iv.csv").read_bytes()
    make_all(data, tmp_path / "f", tmp_path / "t")
    assert (tmp_path / "t" / "table_iv.csv").read_bytes() == first
    assert (tmp_path / "t" / "table_iv.md").read_bytes() == (
        root / "out" / "paper_tables" / "table_iv.md"
    ).read_bytes()
    # PNGs too: metadata carries no version or time, Agg is deterministic.
    assert (tmp_path / "f" / "fig6_total_reward.png").read_bytes() == (
        root / "out" / "figures" / "fig6_total_reward.png"
    ).read_bytes()


def test_figures_exist_and_are_valid(full):
    root = full[0]
    figs = root / "out" / "figures"
    for name in ("fig6_total_reward", "fig7_max_q", "success_rate", "trajectories"):
        data = (figs / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        assert len(data) > 20_000
    # Every figure has a vector PDF beside its PNG.
    pngs = sorted(figs.rglob("*.png"))
    assert pngs
    for png in pngs:
        data = png.with_suffix(".pdf").read_bytes()
        assert data[:5] == b"%PDF-"
        assert len(data) > 5_000


def test_every_figure_title_names_its_regime(full):
    import matplotlib.pyplot as plt

    from repro.report.figures import curve_figure, success_figure, trajectory_figure

    ds = load(full[1])
    table = full[3]
    regime = "paper's loop, stage 3 (obstacles)"
    for fig in (
        curve_figure(ds, "total_reward", "total reward", "Fig. 6", regime=regime),
        success_figure(ds, table, pd.DataFrame(), regime=regime),
        trajectory_figure(ds, regime=regime),
    ):
        assert regime in " ".join(fig.get_suptitle().split())  # wrapped lines join
        plt.close(fig)


def test_a_one_panel_figure_title_stays_inside_the_figure(full):
    import matplotlib.pyplot as plt

    from repro.report.figures import curve_figure

    ds = load(full[1])
    regime = "paper's loop, stage 2 (four static cylinders)"
    fig = curve_figure(ds, "total_reward", "total reward", "Fig. 6", [PAPER_METHODS[0]], regime)
    renderer = fig.canvas.get_renderer()
    fig.draw(renderer)
    title = fig.get_suptitle()
    extent = fig._suptitle.get_window_extent(renderer)
    assert extent.x0 >= 0 and extent.x1 <= fig.bbox.width, title
    assert regime in " ".join(title.split())
    plt.close(fig)


def test_success_figure_legend_sits_outside_the_axes(full):
    import matplotlib.pyplot as plt

    from repro.report.figures import success_figure

    fig = success_figure(load(full[1]), full[3], pd.DataFrame())
    assert all(ax.get_legend() is None for ax in fig.axes)  # no legend over the curves
    assert len(fig.legends) == 1
    plt.close(fig)


def test_trajectories_draw_the_goal_radius(full):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from repro.report.figures import GOAL_RADIUS, trajectory_figure

    fig = trajectory_figure(load(full[1]))
    radii = {round(p.radius, 6) for ax in fig.axes for p in ax.patches if isinstance(p, Circle)}
    assert GOAL_RADIUS in radii
    plt.close(fig)


def test_headline_table_puts_the_paper_beside_each_regime(full):
    md = (full[0] / "out" / "paper_tables" / "headline.md").read_text()
    header = md.splitlines()[0]
    assert header.startswith("| method | paper (Table IV) | ideal task, stage 1 |")
    assert "| DQN + GRU + action skipping (proposed) | 87% · 7.3 s |" in md
    table = full[3]
    row = table[(table.method == "dqn_gru") & (table.episodes == 3000)].iloc[0]
    ours = f"{100 * row.success_rate:.0f}% · {row.time_to_goal_s:.1f} s"
    assert f"| DQN + GRU | 57% · 10.8 s | {ours} |" in md


def test_gif_captions_come_from_the_evaluation_rows(full):
    root, data = full[0], full[1]
    text = (root / "out" / "figures" / "gifs" / "captions.md").read_text()
    for method in METHODS:
        row = pd.read_csv(data / "runs" / method / "seed0" / "eval_3000.csv").iloc[0]
        assert row["case"] == 0
        steps = int(row["steps"])
        if row["success"] == 1:
            said = f"reaches the goal in {steps} steps ({0.2 * steps:.1f} s)"
        else:
            said = f"{'collides' if row['collided'] == 1 else 'times out'} after {steps} steps"
        assert f"{said}</th>" in text, method
        assert f'src="figures/gifs/{method}.gif"' in text


def test_markdown_contents(full):
    md = (full[0] / "out" / "paper_tables" / "table_iv.md").read_text()
    assert "| DQN alone | 3000 | 3 |" in md
    assert "87%" in md  # the paper's number sits next to ours
    assert "Holm p" in md and "Cohen's d" in md and "detectable d" in md
    assert "incomplete" not in md
    for a, b in (("dqn", "dqn_gru"), ("dqn", "dqn_gru_skip"), ("dqn_gru", "dqn_gru_skip")):
        assert f"| {a} | {b} | 3/3 |" in md


def test_missing_and_unfinished_runs(tmp_path):
    data = make_data(tmp_path / "data", skip={("dqn_gru", 2)}, unfinished={("dqn", 1)})
    warnings, table = run_all(data, tmp_path / "out")
    assert any("runs/dqn_gru/seed2" in w and "missing" in w for w in warnings)
    assert any("runs/dqn/seed1" in w and "unfinished" in w for w in warnings)
    seeds = table.set_index(["method", "episodes"])["seeds"]
    assert (seeds.loc["dqn_gru"] == 2).all()
    assert (seeds.loc["dqn"] == 3).all()  # the unfinished run's files are used
    row = table[(table.method == "dqn_gru") & (table.episodes == 500)].iloc[0]
    assert row.success_rate == pytest.approx(np.mean(expected_success("dqn_gru", 0, (0, 1))))
    md = (tmp_path / "out" / "paper_tables" / "table_iv.md").read_text()
    assert "incomplete (2/3 seeds)" in md
    assert "runs/dqn_gru/seed2" in md
    # a grid in progress (7 of its 9 runs finished): its tests are withheld in the short
    # answer and its claims carry the banner, while the complete grid's tests stand
    short = (tmp_path / "out" / "paper_tables" / "short_answer.md").read_text()
    interim = "ideal task, stage 1 (interim: 7 of 9 runs finished, tests withheld)"
    assert interim in short
    assert "| C1 |" not in short  # its only column has no verdict to show
    claims = (tmp_path / "out" / "paper_tables" / "claims.md").read_text()
    assert "**Interim: 7 of 9 runs finished, tests withheld in the short answer.**" in claims
    full_short = make_data(tmp_path / "whole")
    run_all(full_short, tmp_path / "whole_out")
    text = (tmp_path / "whole_out" / "paper_tables" / "short_answer.md").read_text()
    assert "interim" not in text and "| C1 |" in text
    for name in ("fig6_total_reward.png", "fig7_max_q.pdf", "trajectories.png"):
        assert (tmp_path / "out" / "figures" / name).stat().st_size > 5_000


def test_missing_checkpoint_and_no_grid(tmp_path):
    # No grid.json: expected = union of what is found; one run lacks its last evaluation.
    data = tmp_path / "data"
    for m in METHODS:
        for s in (0, 1):
            ck = (500, 1000) if (m, s) == ("dqn", 1) else CHECKPOINTS
            write_run(data / "runs" / m / f"seed{s}", m, s, 60, checkpoints=ck, manifest=False)
    warnings, table = run_all(data, tmp_path / "out")
    assert any("runs/dqn/seed1" in w for w in warnings)
    row = table[(table.method == "dqn") & (table.episodes == 3000)].iloc[0]
    assert row.seeds == 1 and math.isnan(row.success_rate_ci_low)  # one seed: no CI


def test_tampered_file_is_refused(tmp_path):
    data = make_data(tmp_path / "data", seeds=(0, 1))
    path = data / "runs" / "dqn_gru" / "seed1" / "eval_1000.csv"
    raw = bytearray(path.read_bytes())
    raw[-3] = ord("7") if raw[-3] != ord("7") else ord("8")
    path.write_bytes(bytes(raw))
    with pytest.raises(CorruptFileError, match="eval_1000.csv"):
        make_all(data, tmp_path / "f", tmp_path / "t")
    assert not (tmp_path / "t" / "table_iv.csv").exists()


def test_truncated_unfinished_csv_is_refused(tmp_path):
    data = make_data(tmp_path / "data", seeds=(0,), unfinished={("dqn", 0)})
    path = data / "runs" / "dqn" / "seed0" / "episodes.csv"
    path.write_bytes(path.read_bytes()[:-1])  # no final newline
    with pytest.raises(CorruptFileError, match="episodes.csv"):
        load(data)


def test_bootstrap_ci():
    vals = [0.2, 0.35, 0.3, 0.5, 0.4]
    ref = sps.bootstrap(
        (np.array(vals),), np.mean, method="percentile", rng=np.random.default_rng(3)
    ).confidence_interval
    assert stats.bootstrap_ci(vals, seed=3) == pytest.approx((ref.low, ref.high))
    assert stats.bootstrap_ci(vals, seed=3) == stats.bootstrap_ci(vals, seed=3)
    assert all(math.isnan(x) for x in stats.bootstrap_ci([0.4]))
    assert stats.bootstrap_ci([0.5, 0.5, 0.5]) == (0.5, 0.5)


def test_holm_hand_example():
    # Sorted 0.01, 0.02, 0.04, 0.30 -> x4, x3, x2, x1 = 0.04, 0.06, 0.08, 0.30 (monotone).
    adj = stats.holm([0.04, 0.01, 0.30, 0.02])
    np.testing.assert_allclose(adj, [0.08, 0.04, 0.30, 0.06])
    # Running maximum and the cap at 1: 0.03*3=0.09, 0.031*2=0.062 -> 0.09, 0.9*1 -> 0.9.
    np.testing.assert_allclose(stats.holm([0.031, 0.03, 0.9]), [0.09, 0.09, 0.9])
    np.testing.assert_allclose(stats.holm([0.6, 0.7]), [1.0, 1.0])
    out = stats.holm([0.01, math.nan, 0.04])
    assert out[0] == pytest.approx(0.02) and math.isnan(out[1]) and out[2] == pytest.approx(0.04)


def test_welch_and_cohens_d():
    a, b = [0.3, 0.35, 0.4, 0.28, 0.33], [0.5, 0.62, 0.55, 0.7, 0.58]
    ref = sps.ttest_ind(a, b, equal_var=False)
    assert stats.welch(a, b) == pytest.approx((ref.statistic, ref.pvalue))
    sp = math.sqrt((np.var(a, ddof=1) + np.var(b, ddof=1)) / 2)  # equal n pooled SD
    assert stats.cohens_d(a, b) == pytest.approx((np.mean(a) - np.mean(b)) / sp)
    assert math.isnan(stats.welch([0.3], b)[1])
    assert stats.probability_of_improvement(a, b) == 1.0


def test_detectable_effect_size():
    # Facts: d=2 needs 6 seeds per group, 1.5 needs 9, 1 needs 17 (80% power, alpha 0.05).
    assert stats.required_seeds(2.0) == 6
    assert stats.required_seeds(1.5) == 9
    assert stats.required_seeds(1.0) == 17
    assert stats.detectable_effect_size(17) == pytest.approx(1.0, abs=0.1)
    assert stats.detectable_effect_size(5) == pytest.approx(2.0, abs=0.1)
    # n=6 is the first n to reach d=2, so its own threshold lies just below 2 (1.80).
    assert 1.7 < stats.detectable_effect_size(6) < 2.0 < stats.detectable_effect_size(5)
    assert stats.power_two_sample(stats.detectable_effect_size(9), 9) == pytest.approx(0.8)


def test_smoothing_and_band():
    assert smoothing_window(3000) == 50 and smoothing_window(200) == 10
    assert smoothing_window(5) == 1
    m = pd.DataFrame({0: [1.0, 2.0, 3.0, 4.0], 1: [3.0, 4.0, np.nan, np.nan]})
    sm = smooth(m, 2)
    np.testing.assert_allclose(sm[0], [1.0, 1.5, 2.5, 3.5])
    assert sm[1].isna().tolist() == [False, False, True, True]
    mean, lo, hi, n = mean_band(sm)
    assert n.tolist() == [2, 2, 1, 1]
    ref = sps.t.interval(0.95, 1, loc=2.0, scale=sps.sem([1.0, 3.0]))
    assert (lo[0], hi[0]) == pytest.approx(ref)
    assert mean[2] == 2.5 and math.isnan(lo[2])


def test_time_to_goal_note_names_seeds_without_a_success(tmp_path, monkeypatch):
    # dqn at the first checkpoint: successes = round(20 * 0.05) - seed % 3 -> seed 0: 1 case,
    # seeds 1 and 2: none, so its time to goal is seed 0's alone.
    monkeypatch.setitem(BASE, "dqn", 0.05)
    data = make_data(tmp_path / "data")
    _, table = run_all(data, tmp_path / "out")
    row = table[(table["method"] == "dqn") & (table["episodes"] == CHECKPOINTS[0])].iloc[0]
    assert row["seeds"] == 3 and row["time_to_goal_s"] == pytest.approx(5.0)
    md = (tmp_path / "out" / "paper_tables" / "table_iv.md").read_text()
    first = f"| DQN alone | {CHECKPOINTS[0]} | 3 |"
    line = next(ln for ln in md.splitlines() if ln.startswith(first))
    assert line.endswith("| time to goal over 1 of 3 seeds (others: no success) |"), line
    # Rows where every seed succeeded somewhere carry no note.
    gru = next(ln for ln in md.splitlines() if ln.startswith(f"| DQN + GRU | {CHECKPOINTS[0]} |"))
    assert gru.endswith("|  |"), gru


def test_dense_checkpoint_runs_get_their_own_tables_and_figures(tmp_path):
    data = make_data(tmp_path / "data", seeds=(0, 1))
    make_data(tmp_path / "data" / "supplementary" / "dqn_checkpoints", seeds=(1,))
    make_data(tmp_path / "data" / "supplementary" / "ignored_dir", seeds=(1,))
    warnings = make_all(data, tmp_path / "figures", tmp_path / "tables")
    assert warnings == []
    sub = Path("supplementary") / "dqn_checkpoints"
    main = pd.read_csv(tmp_path / "tables" / "table_iv.csv")
    curve = pd.read_csv(tmp_path / "tables" / sub / "table_iv.csv")
    assert set(main["seeds"]) == {2} and set(curve["seeds"]) == {1}
    assert (tmp_path / "figures" / sub / "success_rate.png").stat().st_size > 0
    assert not (tmp_path / "tables" / "supplementary" / "ignored_dir").exists()


def test_outputs_whose_data_left_are_removed_and_nothing_else(tmp_path, capsys):
    import shutil

    from repro.report import RECORD

    data = make_data(tmp_path / "data", seeds=(0, 1), methods=tuple(BASE))  # with ablations
    make_data(tmp_path / "data" / "ros_gazebo", seeds=(0, 1))
    make_data(tmp_path / "data" / "supplementary" / "dqn_checkpoints", seeds=(1,))
    figures, tables = tmp_path / "figures", tmp_path / "tables"
    make_all(data, figures, tables)
    made = {p for p in (*figures.rglob("*"), *tables.rglob("*")) if p.is_file()}
    for d in (figures, tables):  # each directory records exactly what was written into it
        listed = {d / n for n in (d / RECORD).read_text().splitlines()}
        assert listed == {p for p in made if d in p.parents and p.name != RECORD}
    assert (figures / "fig6_total_reward_ablations.png").is_file()
    keep = [
        figures / "gifs" / "dqn.gif",
        figures / "ros_gazebo" / "notes.txt",
        tables / "old" / "table_iv.md",  # a user's copy, under an output's name
    ]
    for p in keep:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("not an output of make_all")

    shutil.rmtree(data / "ros_gazebo")
    shutil.rmtree(data / "supplementary")
    capsys.readouterr()
    make_all(data, figures, tables)
    assert "removed" in capsys.readouterr().err
    assert not (tables / "ros_gazebo").exists() and not (tables / "supplementary").exists()
    assert not (figures / "supplementary").exists()
    assert [p.name for p in (figures / "ros_gazebo").iterdir()] == ["notes.txt"]
    assert all(p.read_text() == "not an output of make_all" for p in keep)
    top = {p for p in made if p.parent in (figures, tables)}
    assert all(p.is_file() for p in top)  # the grid's own outputs were written again


@pytest.mark.parametrize("layout", ["same", "figures_in_tables", "tables_in_figures"])
def test_overlapping_output_directories_keep_every_output(tmp_path, layout):
    data = make_data(tmp_path / "data", seeds=(0, 1))
    out = tmp_path / "out"
    figures, tables = {
        "same": (out, out),
        "figures_in_tables": (out / "figures", out),
        "tables_in_figures": (out, out / "tables"),
    }[layout]
    make_all(data, tmp_path / "apart" / "f", tmp_path / "apart" / "t")
    expected = {p.name for p in (tmp_path / "apart").rglob("*") if p.is_file()}
    for _ in range(2):  # the second call reads the records the first one wrote
        make_all(data, figures, tables)
        assert {p.name for p in out.rglob("*") if p.is_file()} == expected


def test_an_obstacle_regime_says_the_papers_numbers_are_another_task(tmp_path):
    data = make_data(tmp_path / "data", seeds=(0, 1))
    make_data(tmp_path / "data" / "ros_gazebo_stage3", seeds=(0, 1))
    for run in (tmp_path / "data" / "ros_gazebo_stage3" / "runs").glob("*/seed*"):
        (run / "config.json").write_text(json.dumps({"task": {"stage": 3}}))
    make_all(data, tmp_path / "f", tmp_path / "t")
    note = "These runs trained on stage 3, with obstacles: another task"
    assert note in (tmp_path / "t" / "ros_gazebo_stage3" / "table_iv.md").read_text()
    assert "These runs trained on stage" not in (tmp_path / "t" / "table_iv.md").read_text()


@pytest.mark.parametrize("stage, cylinders, rings", [(1, 0, 0), (2, 4, 0), (3, 4, 2)])
def test_trajectories_draw_the_stages_cylinders(stage, cylinders, rings):
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    from repro.env.navigation import OBSTACLE_POSITIONS, OBSTACLE_RADIUS
    from repro.report.figures import _draw_obstacles

    fig, ax = plt.subplots()
    handles = _draw_obstacles(ax, {stage})
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    filled = [c for c in circles if c.get_fill()]
    assert len(filled) == cylinders and len(circles) - len(filled) == rings
    assert len(handles) == (cylinders > 0) + (rings > 0)
    if cylinders:
        assert sorted(c.center for c in filled) == sorted(OBSTACLE_POSITIONS)
        assert {c.radius for c in filled} == {OBSTACLE_RADIUS}
    if rings:  # the band a cylinder's edge sweeps about the origin, 0.6 * sqrt(2) -+ 0.15 m
        radii = sorted(c.radius for c in circles if not c.get_fill())
        assert radii == pytest.approx([0.6 * 2**0.5 - 0.15, 0.6 * 2**0.5 + 0.15])
    plt.close(fig)


def test_the_runs_evaluated_without_skipping_are_marked_rows_and_claims(tmp_path):
    # The sweep's without_skipping family (here: dqn_gru_skip's own evaluations with every
    # case solved 1 s faster, standing in for skip 1) is read from data/conditions/.
    from repro.report import load
    from repro.report.claims import claims_table, without_skipping_key
    from repro.report.conditions import without_skipping_cases, without_skipping_per_seed
    from repro.report.tables import per_seed_eval

    data = make_data(tmp_path / "data", seeds=(0, 1, 2, 3, 4))
    family = data / "conditions" / "without_skipping" / "runs" / "dqn_gru_skip"
    for s in range(5):
        for c in CHECKPOINTS:
            ev = pd.read_csv(data / "runs" / "dqn_gru_skip" / f"seed{s}" / f"eval_{c}.csv")
            ev["time_to_goal_s"] = ev["time_to_goal_s"] - 1.0
            (family / f"seed{s}").mkdir(parents=True, exist_ok=True)
            ev.to_csv(family / f"seed{s}" / f"eval_{c}.csv", index=False)
    cases = without_skipping_cases(data)
    key = without_skipping_key("dqn_gru_skip")
    assert set(cases) == {key} and len(cases[key]) == 5 * len(CHECKPOINTS)
    seeds = without_skipping_per_seed(cases)
    ds = load(data)
    own = per_seed_eval(ds).query("method == 'dqn_gru_skip'").set_index(["episodes", "seed"])
    mine = seeds.set_index(["episodes", "seed"]).loc[own.index]
    assert list(mine["success_rate"]) == list(own["success_rate"])
    assert list(mine["time_to_goal_s"]) == pytest.approx(list(own["time_to_goal_s"] - 1.0))
    table = claims_table(ds, per_seed_eval(ds), seeds, cases)
    rows = table[table["better"] == key]
    assert set(rows["worse"]) == {"dqn_gru", "dqn"}
    assert set(rows["endpoint"]) == {"primary", "exploratory"}
    assert rows["family"].nunique() == 3 * len(CHECKPOINTS)  # C1, C2, paired C2 per checkpoint
    out = tmp_path / "out"
    make_all(data, out / "figures", out / "paper_tables")
    md = (out / "paper_tables" / "table_iv.md").read_text()
    assert md.count(", evaluated without skipping |") == len(CHECKPOINTS)
    short = (out / "paper_tables" / "short_answer.md").read_text()
    assert "`dqn_gru_skip, evaluated without skipping` > `dqn_gru`" in short


def test_a_cell_where_every_seed_is_equal_says_so_instead_of_a_zero_width_interval():
    from repro.report.tables import fmt_ci

    assert fmt_ci(100.0, 100.0, ".1f") == " (every seed)"
    assert fmt_ci(90.0, 99.5, ".1f") == " [90.0, 99.5]"


def test_incomplete_counts_each_methods_own_planned_seeds():
    # a grid whose ablation plans 5 seeds beside 10 of the paper's methods (the stage-2 grid)
    from repro.report.tables import _table_iv_rows

    table = pd.DataFrame(
        {"method": ["dqn", "dqn_nodrop"], "episodes": [500, 500], "seeds": [10, 3]}
        | {c: [0.5, 0.5] for c in ("success_rate", "success_rate_ci_low", "success_rate_ci_high")}
        | {c: [8.0, 8.0] for c in ("time_to_goal_s", "time_to_goal_ci_low", "time_to_goal_ci_high")}
        | {"paper_success_rate": [0.26, float("nan")], "paper_time_to_goal_s": [15.7, float("nan")]}
    )
    per_seed = pd.DataFrame(
        {"method": ["dqn"] * 10 + ["dqn_nodrop"] * 3, "episodes": 500, "time_to_goal_s": 8.0}
    )
    rows = _table_iv_rows(
        table, per_seed, 10, {"dqn": list(range(10)), "dqn_nodrop": [0, 1, 2, 3, 4]}
    )
    assert "incomplete" not in rows[0]
    assert "incomplete (3/5 seeds)" in rows[1]
