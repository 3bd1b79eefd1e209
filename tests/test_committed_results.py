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
    for name in ("table_iv.csv", "claims.md"):
        assert (tmp_path / "tables" / name).read_bytes() == (TABLES / name).read_bytes(), name
