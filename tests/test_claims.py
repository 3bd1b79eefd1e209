"""The claims report: verdicts follow the data's direction and significance."""

from pathlib import Path

import numpy as np
import pytest
from test_report import make_data

from repro.report import load
from repro.report.claims import claims_table
from repro.report.tables import per_seed_eval


def test_verdicts_on_synthetic_data_with_a_known_ordering(tmp_path):
    # Synthetic success rates: dqn_gru_skip 0.7 > dqn_gru 0.45 > dqn 0.3 (minus seed % 3 / 20)
    ds = load(make_data(tmp_path / "data", seeds=(0, 1, 2, 3, 4, 5)))
    table = claims_table(ds, per_seed_eval(ds))
    c1 = table[(table["claim"] == "C1") & (table["episodes"] == 3000)]
    assert (c1["verdict"] == "supported").all(), c1
    skip_vs_dqn = c1[(c1["better"] == "dqn_gru_skip") & (c1["worse"] == "dqn")].iloc[0]
    expected = np.mean([(int(round(20 * 0.8)) - s % 3) / 20 for s in range(6)])
    assert skip_vs_dqn["mean_better"] == expected
    # Times to goal are equal across methods in the synthetic data: no verdict of support.
    paired = table[table["measure"] == "time to goal, paired over the cases both solve"]
    # the same case takes the same time in every method: every paired difference is zero
    assert set(paired["verdict"]) == {"no difference (every seed equal)"}
    c2 = table[(table["claim"] == "C2") & (table["measure"] == "time_to_goal_s")]
    assert not (c2["verdict"] == "supported").any()
    assert set(c2["verdict"]) <= {
        "paper's direction, not significant",
        "opposite direction, not significant",
        "not testable",
    }
    # Holm-adjusted p-values are never below the raw ones
    assert (table["p_holm"].dropna() >= table["p"].dropna() - 1e-12).all()
    # Max-Q grows with BASE in the synthetic logs: proposed > dqn early on
    c4 = table[(table["claim"] == "C4") & (table["measure"].str.startswith("mean max-Q"))]
    assert (c4["verdict"] == "supported").all()


def test_reversed_data_is_contradicted(tmp_path, monkeypatch):
    import test_report

    monkeypatch.setitem(test_report.BASE, "dqn", 0.7)
    monkeypatch.setitem(test_report.BASE, "dqn_gru_skip", 0.3)
    ds = load(make_data(tmp_path / "data", seeds=(0, 1, 2, 3, 4, 5)))
    table = claims_table(ds, per_seed_eval(ds))
    row = table[
        (table["claim"] == "C1")
        & (table["episodes"] == 3000)
        & (table["better"] == "dqn_gru_skip")
        & (table["worse"] == "dqn")
    ].iloc[0]
    assert row["verdict"] == "contradicted"


def test_saturated_success_is_no_difference_not_untestable(tmp_path, monkeypatch):
    # Every seed of every method succeeds on every case (what our MuJoCo task gives): Welch
    # is undefined, but "no difference" is a fact, not an untestable claim.
    import test_report

    for method in ("dqn", "dqn_gru", "dqn_gru_skip"):
        monkeypatch.setitem(test_report.BASE, method, 1.0)
    ds = load(make_data(tmp_path / "data", seeds=(0, 3, 6)))  # seed % 3 == 0: no case lost
    table = claims_table(ds, per_seed_eval(ds))
    c1 = table[table["claim"] == "C1"]
    assert len(c1) == 9
    assert (c1["mean_better"] == 1.0).all() and (c1["mean_worse"] == 1.0).all()
    assert (c1["verdict"] == "no difference (every seed equal)").all(), c1["verdict"]


def test_constant_but_different_groups_say_their_direction():
    from repro.report.claims import _verdict

    a, b = np.array([0.9, 0.9]), np.array([0.8, 0.8])
    assert _verdict(True, float("nan"), a, b) == "paper's direction, no variance"
    assert _verdict(False, float("nan"), a, b) == "opposite direction, no variance"
    assert _verdict(True, float("nan"), a, np.array([0.8])) == "not testable"


def _hand_welch(a, b):
    """Welch's t and two-sided p written out: t = (ma - mb) / sqrt(va/na + vb/nb), df by
    Welch-Satterthwaite."""
    from scipy import stats as sps

    a, b = np.asarray(a, float), np.asarray(b, float)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / np.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    return t, 2 * sps.t.sf(abs(t), df)


def _hand_holm(p):
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, (len(p) - rank) * p[i])
        out[i] = min(running, 1.0)
    return out


# C3 and C4 on a small synthetic set whose per-seed measures are known in closed form:
# 700 episodes; a collision when episode % K == seed; total reward A + seed on odd episodes,
# 0 on even ones; max-Q 0 before episode R + 10 seed, then L (0.99 L in the last 100).
K = {"dqn": 4, "dqn_gru": 5, "dqn_gru_skip": 10}
A = {"dqn": 9.0, "dqn_gru": 6.0, "dqn_gru_skip": 3.0}
R = {"dqn": 300, "dqn_gru": 200, "dqn_gru_skip": 150}
L = {"dqn": 1.0, "dqn_gru": 1.5, "dqn_gru_skip": 2.0}
SEEDS3 = (0, 1, 2)


def _synthetic_dataset(tmp_path):
    import pandas as pd

    from repro.report.data import Dataset, Run

    runs = {}
    e = np.arange(1, 701)
    for m in K:
        for s in SEEDS3:
            rise = R[m] + 10 * s
            q = np.where(e >= rise, L[m], 0.0)
            q[e > 600] = 0.99 * L[m]
            frame = pd.DataFrame(
                {
                    "episode": e,
                    "total_reward": np.where(e % 2 == 1, A[m] + s, 0.0),
                    "mean_max_q": q,
                    "collided": (e % K[m] == s).astype(int),
                }
            )
            runs[(m, s)] = Run(m, s, tmp_path, True, frame)
    return Dataset(tmp_path, runs, list(K), list(SEEDS3), [], 700, [])


def _by_hand(m, s):
    """The four per-seed measures of (method, seed), counted by hand."""
    n_late = 700 - 300 + 1  # episodes 300..700
    collisions = len(range(300 + (s - 300) % K[m], 701, K[m]))  # e in [300, 700], e % K == s
    odd = 200  # odd episodes in 300..700
    a = A[m] + s
    mean = odd * a / n_late
    std = np.sqrt((odd * a**2 - n_late * mean**2) / (n_late - 1))
    rise = R[m] + 10 * s
    early_q = L[m] * (500 - rise + 1) / 500  # episodes 1..500
    # 50-episode moving average reaches 0.9 * 0.99 L once 45 of its episodes are at L
    return collisions / n_late, std, early_q, rise + 44


def test_c3_and_c4_equal_hand_computed_values():
    import tempfile

    from repro.report.claims import claims_table

    with tempfile.TemporaryDirectory() as tmp:
        import pandas as pd

        table = claims_table(_synthetic_dataset(Path(tmp)), pd.DataFrame())
    # collisions by hand for one case: dqn seed 0 collides at 300, 304, ..., 700
    assert _by_hand("dqn", 0)[0] == 101 / 401
    measures = {
        "collision fraction": 0,
        "std of total reward": 1,
        "mean max-Q, episodes 1-500": 2,
        "episode where smoothed max-Q": 3,
    }
    seen = 0
    for prefix, j in measures.items():
        rows = table[table["measure"].str.startswith(prefix)]
        assert len(rows) == 2 and set(rows["worse"]) == {"dqn"}
        ps = []
        for _, r in rows.iterrows():
            a = [_by_hand(r["better"], s)[j] for s in SEEDS3]
            b = [_by_hand(r["worse"], s)[j] for s in SEEDS3]
            assert r["mean_better"] == pytest.approx(np.mean(a), rel=1e-12)
            assert r["mean_worse"] == pytest.approx(np.mean(b), rel=1e-12)
            t, p = _hand_welch(a, b)
            assert r["t"] == pytest.approx(t, rel=1e-9) and r["p"] == pytest.approx(p, rel=1e-9)
            ps.append(p)
        assert list(rows["p_holm"]) == pytest.approx(_hand_holm(ps), rel=1e-9)
        seen += 1
    assert seen == 4
    # the synthetic proposed methods collide less, spread less, rise earlier and higher
    c3 = table[(table["claim"] == "C3") & ~table["measure"].str.startswith("CV")]
    assert (c3["mean_better"] < c3["mean_worse"]).all()
    # ... but their reward's CV (SD / |mean|) is the same: the reward scales with A alone,
    # which is why the report gives the CV beside the SD
    n_late, odd = 401, 200
    cv = np.sqrt((odd - n_late * (odd / n_late) ** 2) / (n_late - 1)) / (odd / n_late)
    rows = table[table["measure"].str.startswith("CV")]
    assert len(rows) == 2
    assert list(rows["mean_better"]) == pytest.approx([cv, cv], rel=1e-12)
    assert list(rows["mean_worse"]) == pytest.approx([cv, cv], rel=1e-12)
    rise = table[table["measure"].str.startswith("episode where")]
    assert list(rise["mean_better"]) == [R["dqn_gru_skip"] + 10 + 44, R["dqn_gru"] + 10 + 44]


def test_all_equal_seeds_give_no_difference_without_calling_scipy():
    import warnings

    from repro.report import stats
    from repro.report.claims import _family

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy's "catastrophic cancellation" would raise
        assert all(np.isnan(stats.welch([0.97] * 5, [0.97] * 5)))
        rows = _family("C1", "success_rate", 3000, {m: np.full(5, 0.97) for m in K}, True)
    assert {r["verdict"] for r in rows} == {"no difference (every seed equal)"}


def test_every_row_names_its_endpoint_its_family_and_the_primary_test_decides(tmp_path):
    from repro.report import stats

    ds = load(make_data(tmp_path / "data", seeds=(0, 1, 2, 3, 4, 5)))
    table = claims_table(ds, per_seed_eval(ds))
    c1 = table[table["claim"] == "C1"]
    assert set(c1.loc[c1["episodes"] == 3000, "endpoint"]) == {"primary"}
    assert set(c1.loc[c1["episodes"] != 3000, "endpoint"]) == {"exploratory"}
    assert set(table.loc[table["measure"].str.startswith("std of"), "endpoint"]) == {"exploratory"}
    # one family per row, and within it both tests are Holm-corrected over the same pairs
    for _family_name, g in table.groupby("family"):
        assert list(g["p_holm"]) == pytest.approx(list(stats.holm(g["p"])), nan_ok=True)
        assert list(g["p_permutation_holm"]) == pytest.approx(
            list(stats.holm(g["p_permutation"])), nan_ok=True
        )
    row = c1[(c1["episodes"] == 3000) & (c1["worse"] == "dqn")].iloc[0]
    a = per_seed_eval(ds).query("method == 'dqn_gru_skip' and episodes == 3000")["success_rate"]
    b = per_seed_eval(ds).query("method == 'dqn' and episodes == 3000")["success_rate"]
    assert row["p_permutation"] == pytest.approx(stats.permutation_test(a, b))


def test_a_verdict_near_alpha_is_borderline_not_null():
    from repro.report.claims import _verdict

    a, b = np.array([0.9, 0.8, 0.85]), np.array([0.5, 0.6, 0.55])
    # the case: the primary (permutation) below 0.05, Welch's Holm p at 0.051
    assert _verdict(True, 0.03, a, b, p_other=0.051) == "borderline, paper's direction"
    assert _verdict(True, 0.06, a, b, p_other=0.2) == "borderline, paper's direction"
    assert _verdict(True, 0.2, a, b, p_other=0.3) == "paper's direction, not significant"
    assert _verdict(False, 0.01, a, b, p_other=0.02) == "contradicted"


def test_paired_time_to_goal_compares_the_cases_both_solve():
    import pandas as pd

    from repro.report.claims import paired_time_differences

    def ev(success, times):
        return pd.DataFrame({"case": range(4), "success": success, "time_to_goal_s": times})

    nan = float("nan")
    cases = {
        "a": {
            (0, 10): ev([1, 1, 0, 1], [5.0, 6.0, nan, 30.0]),
            (1, 10): ev([0, 0, 0, 0], [nan] * 4),
        },
        "b": {
            (0, 10): ev([1, 0, 1, 1], [4.0, nan, 9.0, 20.0]),
            (1, 10): ev([1, 1, 1, 1], [1.0] * 4),
        },
    }
    d = paired_time_differences(cases, "a", "b", 10)
    # seed 0: cases 0 and 3 both solved; seed 1: none in common (left out)
    assert list(d["seed"]) == [0] and d["cases"].item() == 2
    assert d["a"].item() == pytest.approx(17.5) and d["b"].item() == pytest.approx(12.0)
    assert d["diff"].item() == pytest.approx(5.5)
