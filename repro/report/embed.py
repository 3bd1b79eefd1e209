"""Quote generated tables inside a hand-written report, and keep the quotes current.

A report (``REPRODUCTION.md``) marks where a generated file goes::

    <!-- BEGIN GENERATED paper_tables/table_iv.md -->
    ...replaced by the file's text, headings one level down...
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
    """The file's text as quoted in the report: each heading one level down."""
    return re.sub(r"(?m)^(#+ )", r"#\1", text)


def _check_markers(doc: str, path: Path) -> None:
    begins = re.findall(r"<!-- BEGIN GENERATED ([^ ]+) -->", doc)
    blocks = [m.group("name") for m in _BLOCK.finditer(doc)]
    if begins != blocks:
        raise CorruptFileError(f"{path}: a GENERATED block has no matching END marker")


def _sources(doc: str, root: Path) -> dict[str, str]:
    out = {}
    for m in _BLOCK.finditer(doc):
        name = m.group("name")
        src = root / name
        if not src.is_file():
            raise FileNotFoundError(f"{src}: quoted in the report but not generated")
        out[name] = quoted(src.read_text())
    return out


def stale_blocks(report: Path, root: Path) -> list[str]:
    """Names of the blocks whose text differs from the file they quote (``root``-relative)."""
    report = Path(report)
    doc = report.read_text()
    _check_markers(doc, report)
    sources = _sources(doc, Path(root))
    return [m.group("name") for m in _BLOCK.finditer(doc) if m.group("body") != sources[m["name"]]]


def refresh(report: Path, root: Path) -> list[str]:
    """Rewrite the stale blocks of ``report`` (atomically); returns their names."""
    report = Path(report)
    doc = report.read_text()
    _check_markers(doc, report)
    sources = _sources(doc, Path(root))
    new = _BLOCK.sub(lambda m: m["begin"] + sources[m["name"]] + m["end"], doc)
    stale = stale_blocks(report, root)
    if new != doc:
        atomic_write_text(report, new)
    return stale
