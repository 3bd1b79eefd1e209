

def test_a_failing_figures_run_leaves_the_previous_outputs_whole(tmp_path, monkeypatch):
    import repro.report as report
    from test_report import make_data

    data = make_data(tmp_path / "data", seeds=(0, 1))
    figures, tables = tmp_path / "figures", tmp_path / "tables"
    report.make_all(data, figures, tables)
    before = {p: p.read_bytes() for p in [*figures.rglob("*"), *tables.rglob("*")] if p.is_file()}
    shutil.rmtree(data / "runs" / "dqn" / "seed1")  # Table IV would change

    def broken(*args, **kwargs):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(report, "make_figures", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        report.make_all(data, figures, tables)
    after = {p: p.read_bytes() for p in [*figures.rglob("*"), *tables.rglob("*")] if p.is_file()}
    assert after == before
    assert not list(tmp_path.glob(".*.tmp-*"))  # the staging directories are gone
