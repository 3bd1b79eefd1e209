"""The claims report: verdicts follow the data's direction and significance."""

import numpy as np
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
    c2 = table[table["claim"] == "C2"]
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
