"""Generated tables quoted in a report: refreshed in place, stale quotes detected."""

import pytest

from repro.__main__ import main
from repro.artifacts import CorruptFileError
from repro.report.embed import quoted, refresh, stale_blocks

DOC = """# Report

Prose before.

<!-- BEGIN GENERATED t/a.md -->
old numbers
<!-- END GENERATED t/a.md -->

Prose between.

<!-- BEGIN GENERATED t/b.md -->
<!-- END GENERATED t/b.md -->
The end.
"""


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "a.md").write_text("# Table A\n\n| x |\n|---|\n| 1 |\n")
    (tmp_path / "t" / "b.md").write_text("## Sub\nb\n")
    (tmp_path / "R.md").write_text(DOC)
    return tmp_path


def test_quoted_moves_headings_two_levels_down_only():
    assert quoted("# A\n## B\ntext # not a heading\n#tag\n") == (
        "### A\n#### B\ntext # not a heading\n#tag\n"
    )


def test_refresh_replaces_only_the_blocks(tree):
    report = tree / "R.md"
    assert stale_blocks(report, tree) == ["t/a.md", "t/b.md"]
    assert refresh(report, tree) == ["t/a.md", "t/b.md"]
    text = report.read_text()
    assert "old numbers" not in text
    assert "<!-- BEGIN GENERATED t/a.md -->\n### Table A\n\n| x |\n|---|\n| 1 |\n<!-- END" in text
    assert "<!-- BEGIN GENERATED t/b.md -->\n#### Sub\nb\n<!-- END GENERATED t/b.md -->" in text
    # Everything outside the blocks is untouched.
    for prose in ("# Report\n\nProse before.\n", "Prose between.", "The end.\n"):
        assert prose in text
    assert stale_blocks(report, tree) == []
    assert refresh(report, tree) == []  # idempotent
    (tree / "t" / "a.md").write_text("# Table A\n\n| x |\n|---|\n| 2 |\n")
    assert stale_blocks(report, tree) == ["t/a.md"]


def test_missing_source_or_end_marker_is_an_error_and_leaves_the_report(tree):
    report = tree / "R.md"
    (tree / "t" / "b.md").unlink()
    with pytest.raises(FileNotFoundError, match="b.md"):
        refresh(report, tree)
    assert report.read_text() == DOC
    report.write_text(DOC.replace("<!-- END GENERATED t/b.md -->", ""))
    with pytest.raises(CorruptFileError, match="END"):
        refresh(report, tree)


def test_cli_rejects_a_missing_report(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    with pytest.raises(SystemExit) as e:
        main(["figures", "--data", str(tmp_path / "data"), "--report", str(tmp_path / "no.md")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "no.md" in err and len(err.strip().splitlines()) == 1
