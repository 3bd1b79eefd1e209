"""`repro smoke` says where it is, line by line, when stdout is not a terminal (a CI log)."""

from repro import smoke


def test_smoke_prints_each_stage_as_it_starts(monkeypatch, capsys, tmp_path):
    import repro.conditions
    import repro.grid
    import repro.report

    seen = []
    monkeypatch.setattr(repro.grid, "write_spec", lambda *a, **k: None)
    monkeypatch.setattr(
        repro.grid, "run_grid", lambda *a, **k: seen.append(capsys.readouterr().out) or []
    )
    monkeypatch.setattr(repro.conditions, "run_sweep", lambda *a, **k: 0)
    monkeypatch.setattr(repro.report, "make_all", lambda *a, **k: [])
    monkeypatch.setattr(smoke, "check_outputs", lambda *a, **k: [])
    monkeypatch.setattr(smoke, "check_conditions", lambda *a, **k: [])
    monkeypatch.setattr(smoke, "check_short_answer", lambda *a, **k: [])
    smoke.run_smoke(str(tmp_path))
    # printed before the training started, not at the end
    assert "smoke: training 6 method(s) x 2 seed(s)" in seen[0]
    rest = capsys.readouterr().out
    assert "smoke: conditions sweep" in rest and "smoke: figures and tables" in rest
