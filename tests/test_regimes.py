"""The short answer across regimes and the skip-vs-latency table, against hand computation."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from repro.layout import regime_title
from repro.report import mechanism, regimes, stats
from repro.report.regimes import Regime, rule_rows


def test_one_sample_matches_the_formula():
    a = np.array([0.6, 0.7, 0.8, 0.65, 0.75])
    t, p = stats.one_sample(a, 0.5)
    t_hand = (a.mean() - 0.5) / (a.std(ddof=1) / math.sqrt(a.size))
    assert t == pytest.approx(t_hand)
    assert p == pytest.approx(2 * sps.t.sf(abs(t_hand), a.size - 1))
    assert all(math.isnan(x) for x in stats.one_sample([1.0, 1.0, 1.0], 0.9))


def test_regime_titles():
    assert regime_title("ideal") == "ideal task, stage 1"
    assert regime_title("ros_gazebo") == "paper's loop, stage 1"
    assert regime_title("ros_gazebo_stage2") == "paper's loop, stage 2 (obstacles)"
    assert regime_title("ideal_stage3") == "ideal task, stage 3 (obstacles)"
    assert regime_title("robotis_screen") == "paper's loop, stage 1, ROBOTIS learner (screen)"


class _Ds:
    checkpoints = [500, 3000]
    expected_runs = None  # no grid.json: never interim


def _regime(per_method, rule=0.6):
    rows = [
        {"method": m, "episodes": e, "seed": k, "success_rate": v}
        for m, vals in per_method.items()
        for e in (500, 3000)
        for k, v in enumerate(vals)
    ]
    refs = pd.DataFrame([{"method": "heading_rule", "success_rate": rule, "time_to_goal_s": 9.0}])
    return Regime("ros_gazebo_stage2", _Ds(), pd.DataFrame(rows), pd.DataFrame(), refs)


def test_methods_are_tested_against_the_rule_with_holm():
    reg = _regime(
        {
            "dqn": [0.40, 0.45, 0.50, 0.42, 0.48],  # clearly below 0.6
            "dqn_gru": [0.55, 0.65, 0.60, 0.58, 0.62],  # around it
            "dqn_gru_skip": [0.6] * 5,  # every seed at the rule
        }
    )
    above = rule_rows(_regime({"dqn": [1.0] * 5})).set_index("method")
    assert above.loc["dqn", "verdict"] == "every seed above the rule"
    out = rule_rows(reg).set_index("method")
    raw = {
        m: stats.one_sample(v, 0.6)[1]
        for m, v in (
            ("dqn", [0.40, 0.45, 0.50, 0.42, 0.48]),
            ("dqn_gru", [0.55, 0.65, 0.60, 0.58, 0.62]),
        )
    }
    holm = stats.holm([raw["dqn"], raw["dqn_gru"]])
    assert out.loc["dqn", "p_holm"] == pytest.approx(holm[0])
    assert out.loc["dqn", "verdict"] == "**below the rule**"
    assert out.loc["dqn_gru", "verdict"] == "n.s."
    assert out.loc["dqn_gru_skip", "verdict"] == "equal (every seed)"


def test_each_reference_rule_is_its_own_family_and_has_its_rows():
    reg = _regime({"dqn": [0.40, 0.45, 0.50, 0.42, 0.48], "dqn_gru": [0.7, 0.8, 0.75, 0.72, 0.78]})
    clear = {"method": "clearance_rule", "success_rate": 0.9, "time_to_goal_s": 10.0}
    reg.references = pd.concat([reg.references, pd.DataFrame([clear])], ignore_index=True)
    vs_heading = rule_rows(reg).set_index("method")
    vs_clearance = rule_rows(reg, "clearance_rule").set_index("method")
    assert (vs_clearance["rule"] == 0.9).all() and (vs_heading["rule"] == 0.6).all()
    raw = [stats.one_sample(v, 0.9)[1] for v in (reg.per_seed.query("episodes == 3000 and "
           "method == @m")["success_rate"] for m in ("dqn", "dqn_gru"))]  # fmt: skip
    assert list(vs_clearance["p_holm"]) == pytest.approx(list(stats.holm(raw)))
    assert vs_heading.loc["dqn_gru", "verdict"] == "**above the rule**"
    assert vs_clearance.loc["dqn_gru", "verdict"] == "**below the rule**"
    from repro.report.claims import COLUMNS

    reg.claims = pd.DataFrame(columns=COLUMNS)
    text = regimes.short_answer_markdown([reg])
    assert "| `dqn_gru` vs the heading rule (success) | **above the rule**" in text
    assert "| `dqn_gru` vs the clearance rule (success) | **below the rule**" in text
    assert "| clearance rule (not learned, uses the LiDAR) | 90% success, 10.00 s to goal |" in text
    assert "| clearance rule, skip 10 (not learned) | not run |" in text


def test_no_rule_no_rows():
    reg = _regime({"dqn": [0.5, 0.6]})
    reg.references = reg.references.iloc[0:0]
    assert rule_rows(reg).empty


def _latency_seeds(slope_by_method, seeds=3, source="runs"):
    """Per-seed rows of the latency conditions: success = 1 + slope * C + a seed offset."""
    rows = []
    for method, slope in slope_by_method.items():
        key = method if source in ("runs", "baselines") else f"{source}/{method}"  # method_key
        for k in range(seeds):
            for c in (0.0, 0.05, 0.1, 0.2, 0.3, 0.4):
                rows.append(
                    {"condition": f"ros_gazebo_C{c:g}", "method": key, "seed": k,
                     "success_rate": 0.9 + slope * c - 0.01 * k + 0.002 * k * k * c}
                )  # fmt: skip
    rows.append({"condition": "ideal", "method": key, "seed": 0, "success_rate": 0.0})
    return pd.DataFrame(rows)


def test_slopes_and_differences_by_hand():
    seeds = pd.concat(
        [
            _latency_seeds({"dqn_gru_skip": -2.0, "dqn_gru": 0.0}, seeds=5),
            _latency_seeds({"dqn_gru_skip": 0.5, "dqn_gru": 0.0}, seeds=5, source="ros_gazebo"),
        ]
    )
    means, slopes = mechanism.skip_latency_tables(seeds)
    ideal = slopes[slopes["trained_in"] == "ideal"].iloc[0]
    # per-seed slope = slope + 0.002 k^2; mean over k = 0..4
    assert ideal.slope_with_skip == pytest.approx(-2.0 + 0.002 * 30 / 5)
    assert ideal.slope_without_skip == pytest.approx(0.002 * 30 / 5)
    # The primary (exact permutation) test: the 5 vs 5 slopes are fully separated, p = 2/252;
    # Holm over the 2 rows doubles it. Welch's is beside it.
    assert ideal.p_permutation == pytest.approx(2 / 252)
    assert ideal.p_permutation_holm == pytest.approx(4 / 252)
    assert ideal.p_holm < ideal.p_permutation_holm
    assert ideal.verdict == "**shrinks with C**"
    ros = slopes[slopes["trained_in"] == "ros_gazebo"].iloc[0]
    assert ros.verdict == "**grows with C**"
    row = means[(means["trained_in"] == "ideal") & (means["latency_s"] == 0.3)].iloc[0]
    assert row.difference == pytest.approx(-2.0 * 0.3)
    # the ideal condition is not a latency condition; pairs without data are left out
    assert set(means["latency_s"]) == {0.0, 0.05, 0.1, 0.2, 0.3, 0.4}
    assert set(slopes["with_skip"]) == {"dqn_gru_skip"}
    text = mechanism.skip_latency_markdown(means, slopes)
    assert "| ideal | `dqn_gru_skip` - `dqn_gru` | +0 | -10 | -20 | -40 | -60 | -80 |" in text
    assert "| 5/5 | 0.016 |" in text and "| Welch p (Holm) |" in text


def test_three_seeds_cannot_reach_significance_under_the_exact_test():
    # 3 vs 3 seeds: 20 splits, the smallest two-sided p is 0.1; Welch's is far smaller, so the
    # two tests fall on either side of 0.05: borderline, not a verdict.
    seeds = _latency_seeds({"dqn_gru_skip": -2.0, "dqn_gru": 0.0}, seeds=3)
    _, slopes = mechanism.skip_latency_tables(seeds)
    row = slopes[slopes["trained_in"] == "ideal"].iloc[0]
    assert row.p_permutation == pytest.approx(0.1) and row.p_holm < 0.05
    assert row.verdict == "borderline, shrinks with C"


def test_the_rule_is_shown_not_tested():
    seeds = _latency_seeds({"heading_rule_skip10": -2.0, "heading_rule": 0.0}, seeds=1,
                           source="baselines")  # fmt: skip
    _, slopes = mechanism.skip_latency_tables(seeds)
    (row,) = slopes.itertuples()
    assert row.trained_in == "not learned" and row.verdict == "not tested (one policy)"
    assert row.slope_with_skip == pytest.approx(-2.0)


def test_short_answer_lists_every_regime_and_escapes_pipes():
    claims = pd.DataFrame(
        [
            dict(claim="C1", measure="success_rate", episodes=3000, better="dqn_gru_skip",
                 worse="dqn", mean_better=0.9, mean_worse=0.5, paper_direction=">", t=5.0,
                 p=0.001, p_holm=0.003, cohens_d=3.1, n_better=5, n_worse=5,
                 verdict="supported"),
            dict(claim="C1", measure="success_rate", episodes=500, better="dqn_gru_skip",
                 worse="dqn", mean_better=0.5, mean_worse=0.5, paper_direction=">", t=0.0,
                 p=1.0, p_holm=1.0, cohens_d=0.0, n_better=5, n_worse=5,
                 verdict="opposite direction, not significant"),
            dict(claim="C3", measure="CV (SD / |mean|)", episodes="all", better="dqn_gru",
                 worse="dqn", mean_better=0.1, mean_worse=0.2, paper_direction="<", t=-1.0,
                 p=0.3, p_holm=0.3, cohens_d=-0.7, n_better=5, n_worse=5,
                 verdict="paper's direction, not significant"),
        ]
    )  # fmt: skip
    reg = _regime({"dqn": [0.5] * 5, "dqn_gru_skip": [0.9] * 5})
    reg.claims = claims
    other = _regime({"dqn": [0.5] * 5})
    other.name, other.claims = "ideal", claims.iloc[0:0]
    text = regimes.short_answer_markdown([other, reg])
    assert "| claim | measure | paper expects | ideal task, stage 1 | paper's loop, stage 2" in text
    row = next(line for line in text.splitlines() if line.startswith("| C1 "))
    # A table with Welch's p only (written before the permutation column) names the test.
    assert row.endswith("|  | **holds**: 0.9 vs 0.5, d = 3.1, Welch p = 0.003 |")
    assert "500" not in row  # C1/C2 only at the last checkpoint
    assert "SD / \\|mean\\|" in text
    # With the primary test's p: it is the p, Welch's beside it.
    reg.claims = claims.assign(p_permutation_holm=[0.024, 1.0, 0.6])
    text = regimes.short_answer_markdown([other, reg])
    row = next(line for line in text.splitlines() if line.startswith("| C1 "))
    assert row.endswith("|  | **holds**: 0.9 vs 0.5, d = 3.1, p = 0.024, Welch 0.003 |")


def test_a_sweep_without_latency_conditions_gives_no_rows():
    seeds = _latency_seeds({"dqn_gru_skip": -1.0, "dqn_gru": 0.0})
    means, slopes = mechanism.skip_latency_tables(seeds[seeds["condition"] == "ideal"])
    assert means.empty and slopes.empty


def test_an_empty_sweep_makes_no_conditions_outputs(tmp_path):
    # run_sweep writes conditions.json before its first evaluation: make_all must not fail
    import json

    from test_report import write_run

    from repro.report import make_all

    write_run(tmp_path / "runs" / "dqn" / "seed0", "dqn", 0, 10, (10,))
    (tmp_path / "conditions").mkdir()
    (tmp_path / "conditions" / "conditions.json").write_text(
        json.dumps([{"name": "ideal", "description": "", "task": {}, "random_start": False}])
    )
    make_all(tmp_path, tmp_path / "f", tmp_path / "t")
    assert (tmp_path / "t" / "table_iv.csv").exists()
    assert not (tmp_path / "t" / "conditions.md").exists()
