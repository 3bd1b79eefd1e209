"""Files on disk: atomic writes, checksums and the per-run manifest.

Every output is written to a temporary file in the same directory and renamed into place,
so a kill never leaves a half-written file where a complete one is expected. A finished
run's ``manifest.json`` records the sha256 and row count of each of its files; readers
(``repro figures``, resume) verify it and refuse data that does not match.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
from pathlib import Path

from repro import layout

MANIFEST = layout.MANIFEST
MANIFEST_FORMAT = 1


class CorruptFileError(RuntimeError):
    """A file on disk is truncated, unreadable or does not match its manifest."""


def current_umask() -> int:
    """The process umask, read without changing it where /proc allows."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> str:
    """Write ``data`` to ``path`` via a temp file + fsync + rename (POSIX-atomic); returns
    the sha256 of ``data`` (what a run records of the file when it writes it).

    The file gets the mode ``open`` would give it (0666 less the umask), not mkstemp's 0600.
    An OSError (a full disk, no permission, a file where a directory should be) is raised
    again with ``path`` as its filename, so the one-line error names it.
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), 0o666 & ~current_umask())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return hashlib.sha256(data).hexdigest()
    except BaseException as e:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.errno and not e.filename:
            raise OSError(e.errno, e.strerror, str(path)) from e
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> str:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj) -> str:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_write_csv(path: str | os.PathLike, frame) -> str:
    """Write a pandas DataFrame as CSV with a fixed float format (byte-stable output)."""
    buf = io.StringIO()
    frame.to_csv(buf, index=False, float_format="%.10g", lineterminator="\n")
    return atomic_write_text(path, buf.getvalue())


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def csv_rows(path: str | os.PathLike) -> int:
    """Data rows of a CSV file (lines minus the header); a file without a header is corrupt."""
    with open(path, "rb") as f:
        data = f.read()
    if not data.endswith(b"\n"):
        raise CorruptFileError(f"{path}: truncated (no final newline)")
    return data.count(b"\n") - 1


def file_record(path: Path) -> dict:
    rec = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
    if path.suffix == ".csv":
        rec["rows"] = csv_rows(path)
    return rec


SELF_CHECKSUM = "manifest_sha256"


def _content_sha256(manifest: dict) -> str:
    """sha256 of a manifest's content: every field but its own checksum, canonical JSON."""
    content = {k: v for k, v in manifest.items() if k != SELF_CHECKSUM}
    return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def write_manifest(run_dir: str | os.PathLike, files: list[str], **fields) -> dict:
    """Record ``files`` (names relative to ``run_dir``) with checksums, plus ``fields``, and
    the checksum of all that (``SELF_CHECKSUM``): a changed config, method or seed is
    refused like a changed file."""
    run_dir = Path(run_dir)
    manifest = {"format": MANIFEST_FORMAT, **fields}
    manifest["files"] = {name: file_record(run_dir / name) for name in sorted(files)}
    manifest[SELF_CHECKSUM] = _content_sha256(manifest)
    atomic_write_json(run_dir / MANIFEST, manifest)
    return manifest


# The manifest's fields and their JSON types (those present; "files" always).
MANIFEST_FIELDS = {"files": dict, "method": str, "seed": int, "config": dict, "versions": dict}


def _manifest_problem(manifest) -> str | None:
    """Why a parsed manifest is not one (wrong format, checksum or shape), or None."""
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        return "unknown manifest format"
    recorded = manifest.get(SELF_CHECKSUM)  # manifests written before it have none
    if recorded is not None and recorded != _content_sha256(manifest):
        return "manifest checksum mismatch (its content was changed)"
    for key, kind in MANIFEST_FIELDS.items():
        value = manifest.get(key, {} if key == "files" else kind())
        if not isinstance(value, kind) or isinstance(value, bool):
            return f"manifest field {key!r} is not a JSON {kind.__name__}: {value!r}"[:200]
    for name, rec in manifest.get("files", {}).items():
        if not (isinstance(rec, dict) and isinstance(rec.get("sha256"), str)):
            return f"manifest entry of {name!r} has no sha256"
    return None


def read_json(path: Path, what: str = "") -> object:
    """``path``'s JSON; unreadable (I/O, syntax, nested too deeply) raises CorruptFileError
    naming it (``what``, e.g. "manifest", says what the file should have been)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError) as e:
        raise CorruptFileError(f"{path}: unreadable{' ' + what if what else ''} ({e})") from e


def read_manifest(run_dir: str | os.PathLike) -> dict | None:
    """The run's manifest, or None when there is none (an unfinished run); a manifest that
    is unreadable, of another format, changed (``SELF_CHECKSUM``) or of the wrong shape
    raises CorruptFileError naming it."""
    path = Path(run_dir) / MANIFEST
    if not path.exists():
        return None
    manifest = read_json(path, "manifest")
    if problem := _manifest_problem(manifest):
        raise CorruptFileError(f"{path}: {problem}")
    return manifest


def verify_run(run_dir: str | os.PathLike) -> dict:
    """Check every file the manifest names against its checksum; return the manifest.

    Raises CorruptFileError naming the first file that is missing or differs.
    """
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    if manifest is None:
        raise CorruptFileError(f"{run_dir}: no {MANIFEST} (run not finished)")
    for name, rec in manifest.get("files", {}).items():
        path = run_dir / name
        if not path.exists():
            raise CorruptFileError(f"{path}: listed in the manifest but missing")
        if sha256_file(path) != rec["sha256"]:
            raise CorruptFileError(f"{path}: checksum differs from {run_dir / MANIFEST}")
    return manifest


def check_place(run_dir: str | os.PathLike, recorded: dict, source) -> None:
    """A run's record (its manifest, or config.json: ``source``) must name the method and
    seed of its directory ``<method>/seed<k>``, so that a run copied under another method or
    seed is refused by every reader alike (``repro figures``, ``evaluate``, ``load_policy``).
    A directory not named ``seed<k>`` has no place to check."""
    run_dir = Path(run_dir).resolve()
    seed = layout.parse_seed_dir(run_dir.name)
    if seed is None:
        return
    place = {"method": run_dir.parent.name, "seed": seed}
    for key, value in place.items():
        if key in recorded and recorded[key] != value:
            raise CorruptFileError(
                f"{source}: {key} {recorded[key]!r} does not match its directory "
                f"{place['method']}/seed{place['seed']}"
            )
