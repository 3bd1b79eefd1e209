"""Quote generated tables inside a hand-written report, and keep the quotes current.

A report (``REPRODUCTION.md``) marks where a generated file goes::

    <!-- BEGIN GENERATED paper_tables/table_iv.md -->
    ...replaced by the file's text, headings two levels down...
    <!-- END GENERATED paper_tables/table_iv.md -->

``make figures`` refreshes the blocks after writing the tables, and a test checks that the
committed report quotes exactly the committed tables: numbers in the report cannot go stale.
"""

from __future__ import annotations

import re
from pathlib import Path

from repro.artifacts import CorruptFileError, atomic_write_text

_BLOCK = re.compile(
    r"(?P<begin><!-- BEGIN GENERATED (?P<name>[^ ]+) -->\n)(?P<body>.*?)"
    r"(?P<end><!-- END GENERATED (?P=name) -->)",
    re.DOTALL,
)


def quoted(text: str) -> str:
    """The file's text as quoted in the report: each heading two levels down, so that a
    table's title sits under the report's section (``##``) that quotes it."""
    return re.sub(r"(?m)^(#+ )", r"##\1", text)


def _read(report: Path, root: Path) -> tuple[str, dict[str, str], list[str]]:
    """The report's text, the quoted text of every block's source, and the stale blocks."""
    doc = report.read_text()
    blocks = list(_BLOCK.finditer(doc))
    if re.findall(r"<!-- BEGIN GENERATED ([^ ]+) -->", doc) != [m["name"] for m in blocks]:
        raise CorruptFileError(f"{report}: a GENERATED block has no matching END marker")
    sources = {}
    for m in blocks:
        src = root / m["name"]
        if not src.is_file():
            raise FileNotFoundError(f"{src}: quoted in the report but not generated")
        sources[m["name"]] = quoted(src.read_text())
    stale = [m["name"] for m in blocks if m["body"] != sources[m["name"]]]
    return doc, sources, stale


def stale_blocks(report: Path, root: Path) -> list[str]:
    """Names of the blocks whose text differs from the file they quote (``root``-relative)."""
    return _read(Path(report), Path(root))[2]


def refresh(report: Path, root: Path) -> list[str]:
    """Rewrite the stale blocks of ``report`` (atomically); returns their names."""
    report = Path(report)
    doc, sources, stale = _read(report, Path(root))
    if stale:
        new = _BLOCK.sub(lambda m: m["begin"] + sources[m["name"]] + m["end"], doc)
        atomic_write_text(report, new)
    return stale
