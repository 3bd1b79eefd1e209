"""The committed results regenerate: `make figures` on the committed data/ writes exactly
the committed paper_tables/table_iv.csv (and claims.md)."""

import subprocess
from pathlib import Path

import pytest

from repro.report import make_all

ROOT = Path(__file__).resolve().parents[1]
DATA, TABLES = ROOT / "data", ROOT / "paper_tables"


def _committed(path: Path) -> bool:
    out = subprocess.run(
        ["git", "ls-files", "--error-unmatch", str(path)], cwd=ROOT, capture_output=True
    )
    return out.returncode == 0


@pytest.mark.skipif(
    not _committed(TABLES / "table_iv.csv"),
    reason="no committed results yet (issue 7 commits them)",
)
def test_make_figures_regenerates_the_committed_table(tmp_path):
    make_all(DATA, tmp_path / "figures", tmp_path / "tables")
    names = ["table_iv.csv", "claims.md"]
    names += [n for n in ("skip_sweep.csv", "skip_sweep.md") if _committed(TABLES / n)]
    for name in names:
        assert (tmp_path / "tables" / name).read_bytes() == (TABLES / name).read_bytes(), name


@pytest.mark.skipif(
    not _committed(ROOT / "REPRODUCTION.md"), reason="no committed report yet (issue 7)"
)
def test_the_report_quotes_the_committed_tables():
    from repro.report.embed import stale_blocks

    text = (ROOT / "REPRODUCTION.md").read_text()
    for name in ("paper_tables/table_iv.md", "paper_tables/claims.md"):
        assert f"<!-- BEGIN GENERATED {name} -->" in text, name
    assert stale_blocks(ROOT / "REPRODUCTION.md", ROOT) == []


def _committed_manifests() -> list[Path]:
    out = subprocess.run(
        [
            "git",
            "ls-files",
            "data/runs/*/seed*/manifest.json",
            "data/supplementary/**/manifest.json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    )
    return [ROOT / line for line in out.stdout.split()]


@pytest.mark.skipif(not _committed_manifests(), reason="no committed runs yet (issue 7)")
def test_all_committed_runs_are_finished_and_share_one_code_version():
    import json

    manifests = [json.loads(p.read_text()) for p in _committed_manifests()]
    assert {m["status"] for m in manifests} == {"finished"}
    versions = {m["versions"]["repro_code"] for m in manifests}
    assert len(versions) == 1, versions


CKPTS = (500, 1000, 3000)  # the main grid's checkpoints
CURVE = DATA / "supplementary" / "dqn_checkpoints" / "runs" / "dqn"


def _committed_curve_runs() -> list[Path]:
    return sorted(p.parent for p in CURVE.glob("seed*/manifest.json") if _committed(p))


@pytest.mark.skipif(not _committed_curve_runs(), reason="no committed checkpoint-curve run")
def test_retraining_with_other_checkpoints_reproduces_the_committed_runs():
    # `make checkpoint-curve` trained the DQN seeds again, in other lockstep groups, with an
    # evaluation every 100 episodes: a run is a function of (config, seed) only, so each log
    # and the shared evaluations are the main grid's, byte for byte.
    names = ["episodes.csv"] + [f"{kind}_{n}.csv" for kind in ("eval", "paths") for n in CKPTS]
    for curve in _committed_curve_runs():
        main = DATA / "runs" / "dqn" / curve.name
        for name in names:
            assert (curve / name).read_bytes() == (main / name).read_bytes(), (curve.name, name)
