"""A run directory on disk: its layout, checkpoints, resume snapshots, manifest and versions.

One training run (a method and a seed) lives in ``<out>/<method>/seed<k>/`` (the names are
``repro.layout``'s):

    config.json           the run's config, written when the run starts
    episodes.csv          one row per episode (schema.EPISODE_COLUMNS): Fig. 6 and Fig. 7 data;
                          a deterministic function of (config, seed)
    timing.csv            wall-clock seconds per episode (not deterministic, kept apart)
    checkpoint_<n>.pt     weights after n episodes, with config and versions
    eval_<n>.csv          the evaluation of those weights (repro.evaluate), paths_<n>.csv
    snapshot/             resume state every ``snapshot_every`` episodes (deleted at the end):
                          state.pt (its payload embedded with a sha256) + replay chunks
    manifest.json         written last: config, versions, checksums of every file above
    .lock                 held (fcntl.flock) by the process training the run; holds its PID

Everything here is read back with ``torch.load(weights_only=True)`` or plain CSV/JSON, so a
crafted file cannot run code. The training loop itself is ``repro.train``.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import io
import json
import os
import platform
import shutil
import stat
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from repro import artifacts, layout, numerics, schema
from repro import env as nav
from repro.agents.networks import StackedQNetwork
from repro.config import ConfigError, RunConfig, run_config_from_dict

SNAPSHOT_FORMAT = 2  # 2: state.pt holds {"format", "sha256", "state": torch.save bytes}
LOCK = layout.LOCK
# Config keys that cannot change a result, so a run may resume with another value.
RESULT_NEUTRAL_KEYS = {"snapshot_every"}
# Source files of the training path: their hash is the code version, recorded as provenance
# (``versions.repro_code``); a result's identity is its numerics version (repro.numerics).
TRAINING_PATH = [
    "agents",
    "config.py",
    "env",
    "evaluate.py",
    "runs.py",
    "schema.py",
    "train.py",
]


run_dir = layout.run_dir


def missing_checkpoint(directory: str | Path, episode: int) -> str:
    """Why ``<directory>/checkpoint_<episode>.pt`` cannot be loaded, and what can: the
    run's checkpoints in episode order, or, for a method's directory, its seed runs."""
    directory = Path(directory)
    path = layout.checkpoint_path(directory, episode)
    seeds = sorted(
        (
            p
            for p in directory.glob("seed*")
            if p.is_dir() and layout.parse_seed_dir(p.name) is not None
        ),
        key=lambda p: layout.parse_seed_dir(p.name),
    )
    found = layout.checkpoints_in(directory)
    if seeds and not found:
        names = ", ".join(p.name for p in seeds)
        return f"{directory} is a method's directory, not a run: pass one of its runs ({names})"
    return f"no {path}; available: {', '.join(map(str, found)) or 'none'}"


def require_checkpoint(directory: str | Path, episode: int) -> Path:
    """``<directory>/checkpoint_<episode>.pt``; FileNotFoundError (``missing_checkpoint``'s
    line) when there is none."""
    path = layout.checkpoint_path(directory, episode)
    if not path.exists():
        raise FileNotFoundError(missing_checkpoint(directory, episode))
    return path


def is_finished(directory: Path) -> bool:
    return (directory / artifacts.MANIFEST).exists()


class RunConflict(ConfigError):
    """A run directory holds a run of another config or numerics version, or is in use."""


# -- a run's identity: config and numerics version against what is on disk -------------------
def config_differences(stored: dict, config: RunConfig) -> list[str]:
    """'key: old -> new' for every key whose value differs between a stored config dict and
    ``config``. Keys missing on either side are not compared (older runs lack newer fields),
    nor are RESULT_NEUTRAL_KEYS."""
    current = json.loads(config.to_json())
    stored = json.loads(json.dumps(stored))
    out: list[str] = []

    def walk(a: dict, b: dict, prefix: str) -> None:
        for key in sorted(set(a) & set(b)):
            name = prefix + key
            if name in RESULT_NEUTRAL_KEYS:
                continue
            if isinstance(a[key], dict) and isinstance(b[key], dict):
                walk(a[key], b[key], name + ".")
            elif a[key] != b[key]:
                out.append(f"{name} {json.dumps(a[key])} -> {json.dumps(b[key])}")

    walk(stored if isinstance(stored, dict) else {}, current, "")
    return out


def _recorded(directory: Path) -> tuple[str, dict | None, dict | None]:
    """(what, stored config, versions) of the run on disk, from its manifest, else its
    snapshot (whose state holds ``code`` and ``numerics``), else its config.json; (what,
    None, None) when there is nothing to compare."""
    manifest = artifacts.read_manifest(directory)
    if manifest is not None:
        return "finished", manifest.get("config"), manifest.get("versions", {})
    if has_snapshot(directory):
        state = _read_snapshot(snapshot_dir(directory))
        return "partial", json.loads(state["config"]), state
    path = directory / layout.CONFIG
    if path.exists():
        return "partial", artifacts.read_json(path), None
    return "partial", None, None


def move_aside(directory: Path) -> Path:
    """Rename a run directory to ``<name>.old-<timestamp>`` (never deletes it)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    target = directory.with_name(f"{directory.name}.old-{stamp}")
    n = 1
    while target.exists():
        target = directory.with_name(f"{directory.name}.old-{stamp}-{n}")
        n += 1
    directory.rename(target)
    return target


def numerics_differences(recorded: dict | None) -> list[str]:
    """['numerics ... -> N'] when a manifest's versions or a snapshot's state was computed
    by other numerics than this code's (``repro.numerics``), else []. A record of none
    (a config.json alone) has nothing to compare."""
    if recorded is None or numerics.numerics_of(recorded) == numerics.NUMERICS:
        return []
    return [f"{numerics.describe(recorded)} -> numerics {numerics.NUMERICS}"]


def _note_source_change(directory: Path, recorded: dict | None) -> None:
    """One info line when a run resumes under other source text but the same numerics."""
    code = (recorded or {}).get("code")
    if code and code != CODE_VERSION:
        print(
            f"info: {directory}: resuming a run of code version {code} under {CODE_VERSION}; "
            f"same numerics ({numerics.NUMERICS}), so it continues",
            file=sys.stderr,
        )


def check_run(directory: Path, config: RunConfig, force_restart: bool = False) -> str:
    """What to do with ``directory`` for ``config``: 'finished' (skip), 'resume' or 'new'.

    A run of another config or numerics version, or with an unreadable snapshot, raises
    RunConflict naming the differences, and a partial run whose files differ from those it
    recorded (or lack a checkpoint) raises CorruptFileError naming the file, unless
    ``force_restart``, which moves it aside. The
    source hash (``repro_code``) is provenance only. A finished run's leftover snapshot (a
    kill after its manifest) is removed.
    """
    directory = Path(directory)
    if not directory.exists():
        return "new"
    try:
        what, stored, recorded = _recorded(directory)
        problems = [] if stored is None else config_differences(stored, config)
        if stored is not None and stored.get("method", config.method) != config.method:
            problems.insert(0, f"method {stored.get('method')!r} -> {config.method!r}")
        problems += numerics_differences(recorded)
        if not problems and what == "partial" and has_snapshot(directory):
            # Before any training: the files the run wrote must be those it recorded, and
            # a run that cannot be finished (a checkpoint gone) is refused now.
            check_written(directory, *written_record(directory))
    except artifacts.CorruptFileError as e:
        if not force_restart:
            raise artifacts.CorruptFileError(
                f"{e}; use another --out, or --force-restart to move the run aside"
            ) from e
        what, problems = "unreadable", [str(e)]
    if problems:
        if not force_restart:
            raise RunConflict(
                f"{directory}: {what} run differs from this one ({'; '.join(problems)}); "
                "use another --out, or --force-restart to move it aside "
                f"(to {directory.name}.old-<timestamp>) and start again"
            )
        moved = move_aside(directory)
        print(f"moved {directory} aside to {moved} ({'; '.join(problems)})", file=sys.stderr)
        return "new"
    if is_finished(directory):
        shutil.rmtree(directory / layout.SNAPSHOT, ignore_errors=True)
        return "finished"
    return "resume" if has_snapshot(directory) else "new"


class RunLock:
    """An exclusive ``fcntl.flock`` on ``<run>/.lock`` while a process trains the run.

    The file holds the holder's PID. It is unlinked on release; acquiring re-checks that the
    locked file is still the one at the path, so an unlink by the previous holder is safe.
    """

    def __init__(self, directory: Path):
        self.directory = Path(directory)
        self.path = self.directory / LOCK
        self.fd: int | None = None

    def acquire(self) -> RunLock:
        self.directory.mkdir(parents=True, exist_ok=True)
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise RunConflict(
                    f"{self.directory}: run in use by PID {holder}; wait for it or stop it"
                ) from None
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def _open(self) -> int:
        """The lock file's descriptor, never through a symlink: a link planted at the path
        would have the run truncate and write into whatever it points to. A lock that is
        not a plain file of its own (a FIFO, a device, a hard link to another file) is
        refused for the same reason: the run truncates it."""
        flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK
        try:
            fd = os.open(self.path, flags, 0o666 & ~artifacts.current_umask())
        except OSError as e:
            if e.errno != errno.ELOOP:
                raise
            raise RunConflict(f"{self.path}: a symlink, not a lock file; remove it") from None
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink > 1:
            os.close(fd)
            raise RunConflict(f"{self.path}: not a lock file of its own (a plain file); remove it")
        return fd

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            if os.stat(self.path).st_ino == os.fstat(self.fd).st_ino:
                os.unlink(self.path)
        except FileNotFoundError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def code_version(entries: list[str] = TRAINING_PATH) -> str:
    """sha256 over source files (default: the training path): provenance, recorded as
    ``repro_code``; what identifies a result is ``repro.numerics``."""
    root = Path(__file__).parent
    h = hashlib.sha256()
    for entry in entries:
        paths = sorted((root / entry).rglob("*")) if (root / entry).is_dir() else [root / entry]
        for p in paths:
            if p.is_file() and p.suffix in (".py", ".xml"):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:16]


# Hashed once, at import: the version of the code that actually runs, even if the files
# change on disk while a long grid is going.
CODE_VERSION = code_version()


def versions() -> dict:
    from importlib.metadata import version

    return {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "mujoco": version("mujoco"),
        "dm_control": version("dm-control"),
        "numpy": np.__version__,
        "repro_code": CODE_VERSION,
        "numerics": numerics.NUMERICS,
        "platform": numerics.platform_key(),
    }


# -- checkpoints: tensors + plain metadata ----------------------------------------------------
def make_network(config: RunConfig, n_models: int) -> StackedQNetwork:
    """An untrained network of the config's architecture (weights to be loaded)."""
    a = config.agent
    gens = [torch.Generator().manual_seed(0) for _ in range(n_models)]
    return StackedQNetwork(
        a.network, nav.OBS_DIM, nav.NUM_ACTIONS, a.hidden, a.dropout, gens, a.history
    )


def save_checkpoint(
    path: Path, net: StackedQNetwork, k: int, config: RunConfig, seed: int, episode: int
) -> str:
    """Model k of ``net`` after ``episode`` episodes; returns the file's sha256."""
    meta = {
        "config": config.to_json(),
        "versions": json.dumps(versions()),
        "seed": seed,
        "episode": episode,
        "method": config.method,
    }
    buf = io.BytesIO()
    torch.save({"model": net.model_state(k), "metadata": meta}, buf)
    return artifacts.atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(
    path: str | Path, device: str = "cpu"
) -> tuple[RunConfig, StackedQNetwork, dict]:
    """(config, a one-model network, metadata) from a checkpoint; never unpickles code."""
    path = Path(path)
    try:
        blob = torch.load(path, map_location=device, weights_only=True)
        meta = blob["metadata"]
        config = run_config_from_dict(json.loads(meta["config"]))
    except FileNotFoundError:
        raise
    except Exception as e:  # truncated, crafted or foreign file
        raise artifacts.CorruptFileError(f"{path}: not a valid checkpoint ({e})") from e
    net = make_network(config, n_models=1).to(device)
    net.load_model_state(0, blob["model"])
    return config, net, meta


def load_run_checkpoint(
    directory: str | Path, episode: int, device: str = "cpu"
) -> tuple[RunConfig, StackedQNetwork, dict]:
    """``load_checkpoint`` of ``<run>/checkpoint_<episode>.pt``, verified first: against the
    sha256 the run recorded (its manifest's, else its snapshot's: ``verify_recorded``), and
    its method, seed, episode and config against the run directory (``<method>/seed<k>``,
    which its manifest must match too, and its manifest or config.json)."""
    directory = Path(directory)
    path = layout.checkpoint_path(directory, episode)
    verify_recorded(directory, path.name)
    manifest = artifacts.read_manifest(directory)
    stored = None
    if manifest is not None:
        artifacts.check_place(directory, manifest, directory / artifacts.MANIFEST)
        stored = manifest.get("config")
    elif (directory / layout.CONFIG).exists():
        stored = artifacts.read_json(directory / layout.CONFIG)
    config, net, meta = load_checkpoint(path, device=device)
    expected = {"episode": episode}
    if manifest is not None:
        expected.update(method=manifest.get("method"), seed=manifest.get("seed"))
    if (seed := layout.parse_seed_dir(directory.resolve().name)) is not None:
        expected["seed"] = seed
        expected["method"] = directory.resolve().parent.name
    for key, value in expected.items():
        if meta.get(key) != value:
            raise artifacts.CorruptFileError(
                f"{path}: checkpoint's {key} is {meta.get(key)!r}, the run directory's {value!r}"
            )
    if config.method != meta.get("method"):
        raise artifacts.CorruptFileError(f"{path}: config and metadata name different methods")
    if stored is not None and (diff := config_differences(stored, config)):
        raise artifacts.CorruptFileError(
            f"{path}: config differs from its run directory's ({'; '.join(diff)})"
        )
    return config, net, meta


def verify_recorded(directory: Path, name: str) -> None:
    """Check one file of a run against the sha256 the run recorded of it. A finished run's
    file must be in its manifest; a partial run's is checked where its snapshot recorded
    it (one written after the last snapshot has no record yet: a resume rewrites it)."""
    directory = Path(directory)
    written, where = written_record(directory)
    path = directory / name
    if name in written:
        if artifacts.sha256_file(path) != written[name]:
            raise artifacts.CorruptFileError(f"{path}: checksum differs from {where}")
    elif is_finished(directory):
        raise artifacts.CorruptFileError(f"{path}: not listed in {where}")


# -- logs and the manifest --------------------------------------------------------------------


def training_summary(run_dir) -> str:
    """One line from a run's episodes.csv and timing.csv: episodes, goals per episode and
    collisions over the last 100 episodes, wall time."""
    import csv

    run_dir = Path(run_dir)
    with open(run_dir / layout.EPISODES, newline="") as f:
        rows = list(csv.DictReader(f))
    wall = float("nan")
    timing = run_dir / layout.TIMING
    if timing.is_file():
        with open(timing, newline="") as f:
            times = list(csv.DictReader(f))
        if times:
            wall = float(times[-1]["wall_s"])
    last = rows[-100:]
    goals = sum(float(r["goals_reached"]) for r in last) / max(len(last), 1)
    collisions = sum(int(float(r["collided"])) for r in last)
    minutes, seconds = divmod(wall, 60) if wall == wall else (float("nan"), float("nan"))
    clock = f"{int(minutes)} min {seconds:.0f} s" if wall == wall else "n/a"
    return (
        f"{run_dir}: {len(rows)} episodes; last {len(last)}: {goals:.2f} goals/episode, "
        f"{collisions} collisions; wall time {clock}"
    )


def write_logs(directory: Path, rows: list, timing: list) -> None:
    artifacts.atomic_write_csv(
        directory / layout.EPISODES, pd.DataFrame(rows, columns=list(schema.EPISODE_COLUMNS))
    )
    artifacts.atomic_write_csv(
        directory / layout.TIMING, pd.DataFrame(timing, columns=list(schema.TIMING_COLUMNS))
    )


def write_evaluation(directory: Path, episode: int, results, paths) -> dict[str, str]:
    """eval_<n>.csv and paths_<n>.csv; returns {name: sha256} of what was written."""
    return {
        path.name: artifacts.atomic_write_csv(path, f)
        for path, f in (
            (layout.eval_path(directory, episode), results),
            (layout.paths_path(directory, episode), paths),
        )
    }


CHECKPOINT_FILES = layout.CHECKPOINT_FILES
checkpoint_files = layout.checkpoint_files


# -- what a run wrote: {name: sha256}, recorded when written, checked before any use -------
def check_written(directory: Path, written: dict[str, str], where: str) -> list[int]:
    """Check the files a run recorded (``written``, from ``where``) against the disk; return
    the checkpoints whose evaluation is missing (recomputed from the checkpoint). A file
    that differs, or a missing checkpoint, raises CorruptFileError naming it."""
    recompute = set()
    for name, sha256 in sorted(written.items()):
        path = directory / name
        if not path.exists():
            kind, episode = layout.parse_checkpoint_file(name)
            if kind == "checkpoint":
                raise artifacts.CorruptFileError(
                    f"{path}: recorded in {where} but missing; its evaluation and the "
                    "training after it cannot be recomputed"
                )
            recompute.add(int(episode))
        elif artifacts.sha256_file(path) != sha256:
            raise artifacts.CorruptFileError(f"{path}: checksum differs from {where}")
    return sorted(recompute)


def written_record(directory: Path) -> tuple[dict[str, str], str]:
    """({name: sha256}, where) of the files the run recorded: its manifest's when finished,
    else its snapshot's (empty for a run without either, or a snapshot made before the
    record existed)."""
    manifest = artifacts.read_manifest(directory)
    if manifest is not None:
        files = manifest.get("files", {})
        return {n: r["sha256"] for n, r in files.items()}, str(directory / artifacts.MANIFEST)
    if has_snapshot(directory):
        state = _read_snapshot(snapshot_dir(directory))
        return dict(state.get("files", {})), str(snapshot_dir(directory) / "state.pt")
    return {}, ""


def finish(
    directory: Path,
    config: RunConfig,
    seed: int,
    rows: list,
    timing: list,
    update: str,
    written: dict[str, str],
) -> None:
    """Final logs, then the manifest (the run counts as finished), then no snapshot.

    ``update`` names the gradient step's implementation (``DQNUpdate.info``); ``written``
    is {name: sha256} of the checkpoint files as the run wrote them: the manifest certifies
    only those bytes."""
    write_logs(directory, rows, timing)
    names = [layout.EPISODES] + checkpoint_files(config.checkpoints)
    missing = sorted(set(names[1:]) - set(written))
    if missing:
        raise artifacts.CorruptFileError(
            f"{directory}: {', '.join(missing)} not written by this run; nothing certified"
        )
    check_written(directory, written, "what the run wrote")
    artifacts.write_manifest(
        directory,
        names,
        status="finished",
        method=config.method,
        seed=seed,
        config=config.to_dict(),
        versions={**versions(), "update": update},
        episodes=len(rows),
        wall_s=timing[-1][1],
    )
    shutil.rmtree(directory / layout.SNAPSHOT, ignore_errors=True)


# -- snapshots (resume) -----------------------------------------------------------------------
def save_snapshot(
    directory: Path,
    config: RunConfig,
    seed: int,
    agent_state: dict,
    replay,
    env_state: dict,
    rows: list,
    timing: list,
    update: str | None = None,
    written: dict[str, str] | None = None,
) -> None:
    """A seed's full state at an episode boundary: new replay rows as a chunk, then state.pt.

    ``written`` is {name: sha256} of the checkpoint files the run wrote so far, as it wrote
    them: a resume checks them (``check_written``) instead of trusting what is on disk.

    ``update`` is the gradient step's numeric path (``DQNUpdate.info``): a resume under
    another one would mix two roundings in one run, so ``load_snapshot`` refuses it.

    state.pt is written last and names every chunk with its checksum, so a kill at any point
    leaves either the previous snapshot or the new one, never a mix.
    """
    snap = snapshot_dir(directory)
    snap.mkdir(parents=True, exist_ok=True)
    chunks = _read_snapshot(snap)["chunks"] if (snap / "state.pt").exists() else []
    start = chunks[-1]["end"] if chunks else 0
    oldest = max(0, replay.rows - replay.capacity)
    if start < oldest:
        # Rows were overwritten since the last chunk (a capacity smaller than a snapshot
        # interval): the ring's whole current content becomes a fresh base chunk.
        chunks, start = [], oldest
    name = f"replay_{start:010d}.npz"
    buf = io.BytesIO()
    np.savez(buf, **replay.export_rows(start, replay.rows))
    data = buf.getvalue()
    artifacts.atomic_write_bytes(snap / name, data)
    chunks = chunks + [
        {
            "name": name,
            "start": start,
            "end": replay.rows,
            "sha256": hashlib.sha256(data).hexdigest(),
        }
    ]
    state = {
        "config": config.to_json(),
        "code": CODE_VERSION,
        "numerics": numerics.NUMERICS,
        "update": update,
        "seed": seed,
        "episode": len(rows),
        "agent": agent_state,
        "task": _encode_arrays(env_state),
        "rows": [tuple(r[c] for c in schema.EPISODE_COLUMNS) for r in rows],  # as in the CSV
        "timing": timing,
        "chunks": chunks,
        "replay_transitions": len(replay),
        "files": dict(written or {}),
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    buf = io.BytesIO()
    torch.save(
        {
            "format": SNAPSHOT_FORMAT,
            "sha256": hashlib.sha256(payload).hexdigest(),
            "state": payload,
        },
        buf,
    )
    artifacts.atomic_write_bytes(snap / "state.pt", buf.getvalue())
    # Chunks the new state.pt no longer names (replaced by a base chunk) go.
    keep = {c["name"] for c in chunks}
    for old in snap.glob("replay_*.npz"):
        if old.name not in keep:
            old.unlink(missing_ok=True)


def snapshot_dir(directory: Path) -> Path:
    """``<run>/snapshot``, refused when it is a symlink: snapshots are written, read and
    removed there, and none of that may reach a directory outside the run."""
    snap = Path(directory) / layout.SNAPSHOT
    if snap.is_symlink():
        raise artifacts.CorruptFileError(f"{snap}: a symlink, not the run's snapshot directory")
    return snap


def has_snapshot(directory: Path) -> bool:
    return (snapshot_dir(directory) / "state.pt").exists()


def load_snapshot(directory: Path, config: RunConfig, replay, update: str | None = None) -> dict:
    """Refills ``replay`` from the snapshot's chunks (refusing another config, numerics version
    or, when both are known, ``update`` path); returns the rest of the saved state:
    ``agent`` (for ``DQNAgent.load_seed_state``), ``env`` (for ``repro.env.set_state``),
    ``rows`` and ``timing`` (the episode logs so far), ``files`` (what the run wrote)."""
    snap = snapshot_dir(directory)
    state = _read_snapshot(snap)
    diff = config_differences(json.loads(state["config"]), config)
    diff += numerics_differences(state)
    if diff:
        raise RunConflict(
            f"{snap / 'state.pt'}: snapshot differs from this run ({'; '.join(diff)}); "
            "use another --out, or --force-restart to move the run aside"
        )
    if update is not None and state.get("update") not in (None, update):
        # --force-restart cannot help here (its check passed: same config and numerics).
        raise RunConflict(
            f"{snap / 'state.pt'}: snapshot differs from this run (update "
            f"{state['update']!r} -> {update!r}): one run never mixes two roundings; resume "
            "with --update as it was (autograd; fused or auto for a fused step), or use "
            f"another --out, or move {directory} away by hand"
        )
    _note_source_change(directory, state)
    for chunk in state["chunks"]:
        path = snap / chunk["name"]
        try:
            data = path.read_bytes()
        except OSError as e:
            raise artifacts.CorruptFileError(f"{path}: missing replay chunk ({e})") from e
        if hashlib.sha256(data).hexdigest() != chunk["sha256"]:
            raise artifacts.CorruptFileError(f"{path}: replay chunk checksum mismatch")
        try:  # a chunk of the right checksum but the wrong content (a re-signed state.pt)
            with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
                replay.import_rows(chunk["start"], {n: arrays[n] for n in arrays.files})
        except (ValueError, KeyError, TypeError, IndexError) as e:
            raise artifacts.CorruptFileError(f"{path}: not a replay chunk of this run ({e})") from e
    if len(replay) != state["replay_transitions"]:
        raise artifacts.CorruptFileError(f"{snap}: replay does not match the snapshot")
    return {
        "agent": state["agent"],
        "env": _decode_arrays(state["task"]),
        "rows": [dict(zip(schema.EPISODE_COLUMNS, r, strict=True)) for r in state["rows"]],
        "timing": [tuple(r) for r in state["timing"]],
        "files": _written_files(directory, config, state),
    }


def _written_files(directory: Path, config: RunConfig, state: dict) -> dict[str, str]:
    """The snapshot's record of the checkpoint files written so far. A snapshot made before
    the record existed has none: its run's files on disk stand in, trusted as they were."""
    if "files" in state:
        return dict(state["files"])
    done = [c for c in config.checkpoints if c <= state["episode"]]
    names = [n for n in checkpoint_files(done) if (directory / n).exists()]
    return {n: artifacts.sha256_file(directory / n) for n in names}


def _read_snapshot(snap: Path) -> dict:
    """state.pt's state, after checking the sha256 of its embedded payload."""
    path = snap / "state.pt"
    try:
        outer = torch.load(path, weights_only=True)
        if not isinstance(outer, dict) or outer.get("format") != SNAPSHOT_FORMAT:
            found = outer.get("format") if isinstance(outer, dict) else None
            raise ValueError(f"snapshot format {found!r}, this code reads {SNAPSHOT_FORMAT}")
        payload = outer["state"]
        if hashlib.sha256(payload).hexdigest() != outer["sha256"]:
            raise ValueError("checksum mismatch")
        return torch.load(io.BytesIO(payload), weights_only=True)
    except Exception as e:
        raise artifacts.CorruptFileError(f"{path}: unreadable snapshot ({e})") from e


def _encode_arrays(obj):
    """numpy arrays -> plain (dtype, shape, bytes) records, which weights_only loading allows."""
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": obj.dtype.str, "shape": list(obj.shape), "data": obj.tobytes()}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _encode_arrays(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_encode_arrays(v) for v in obj]
    return obj


def _decode_arrays(obj):
    if isinstance(obj, dict):
        if "__ndarray__" in obj:
            a = np.frombuffer(obj["data"], dtype=np.dtype(obj["__ndarray__"]))
            return a.reshape(obj["shape"]).copy()
        return {k: _decode_arrays(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode_arrays(v) for v in obj]
    return obj
