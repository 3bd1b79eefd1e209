"""A run directory on disk: its layout, checkpoints, resume snapshots, manifest and versions.

One training run (a method and a seed) lives in ``<out>/<method>/seed<k>/``:

    config.json           the run's config, written when the run starts
    episodes.csv          one row per episode (schema.EPISODE_COLUMNS): Fig. 6 and Fig. 7 data;
                          a deterministic function of (config, seed)
    timing.csv            wall-clock seconds per episode (not deterministic, kept apart)
    checkpoint_<n>.pt     weights after n episodes, with config and versions
    eval_<n>.csv          the evaluation of those weights (repro.evaluate), paths_<n>.csv
    snapshot/             resume state every ``snapshot_every`` episodes (deleted at the end)
    manifest.json         written last: config, versions, checksums of every file above

Everything here is read back with ``torch.load(weights_only=True)`` or plain CSV/JSON, so a
crafted file cannot run code. The training loop itself is ``repro.train``.
"""

from __future__ import annotations

import hashlib
import io
import json
import platform
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from repro import artifacts, schema
from repro import env as nav
from repro.agents.networks import StackedQNetwork
from repro.config import RunConfig, run_config_from_dict

SNAPSHOT_FORMAT = 1
# Source files whose change can change a training result: their hash is the code version.
TRAINING_PATH = [
    "agents",
    "config.py",
    "env",
    "evaluate.py",
    "runs.py",
    "schema.py",
    "train.py",
]


def run_dir(out: str | Path, method: str, seed: int) -> Path:
    return Path(out) / method / f"seed{seed}"


def is_finished(directory: Path) -> bool:
    return (directory / artifacts.MANIFEST).exists()


# The subset an evaluation of a saved checkpoint depends on: the task and the protocol (the
# conditions sweep's cache key; a test recomputes a committed sweep file to back it).
EVALUATION_PATH = ["agents/policy.py", "env", "evaluate.py", "schema.py"]


def code_version(entries: list[str] = TRAINING_PATH) -> str:
    """sha256 over source files (default: the training path, the code a result depends on)."""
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
) -> None:
    """Model k of ``net`` after ``episode`` episodes."""
    meta = {
        "config": config.to_json(),
        "versions": json.dumps(versions()),
        "seed": seed,
        "episode": episode,
        "method": config.method,
    }
    buf = io.BytesIO()
    torch.save({"model": net.model_state(k), "metadata": meta}, buf)
    artifacts.atomic_write_bytes(path, buf.getvalue())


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


# -- logs and the manifest --------------------------------------------------------------------
def write_logs(directory: Path, rows: list, timing: list) -> None:
    artifacts.atomic_write_csv(
        directory / "episodes.csv", pd.DataFrame(rows, columns=list(schema.EPISODE_COLUMNS))
    )
    artifacts.atomic_write_csv(
        directory / "timing.csv", pd.DataFrame(timing, columns=list(schema.TIMING_COLUMNS))
    )


def write_evaluation(directory: Path, episode: int, results, paths) -> None:
    artifacts.atomic_write_csv(directory / f"eval_{episode}.csv", results)
    artifacts.atomic_write_csv(directory / f"paths_{episode}.csv", paths)


def finish(
    directory: Path, config: RunConfig, seed: int, rows: list, timing: list, update: str
) -> None:
    """Final logs, then the manifest (the run counts as finished), then no snapshot.

    ``update`` names the gradient step's implementation (``DQNUpdate.info``)."""
    write_logs(directory, rows, timing)
    names = ["episodes.csv"] + [
        f"{kind}_{c}.{ext}"
        for c in config.checkpoints
        for kind, ext in (("eval", "csv"), ("paths", "csv"), ("checkpoint", "pt"))
    ]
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
    shutil.rmtree(directory / "snapshot", ignore_errors=True)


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
) -> None:
    """A seed's full state at an episode boundary: new replay rows as a chunk, then state.pt.

    state.pt is written last and names every chunk with its checksum, so a kill at any point
    leaves either the previous snapshot or the new one, never a mix.
    """
    snap = directory / "snapshot"
    snap.mkdir(parents=True, exist_ok=True)
    chunks = _read_snapshot(snap)["chunks"] if (snap / "state.pt").exists() else []
    start = chunks[-1]["end"] if chunks else 0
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
        "format": SNAPSHOT_FORMAT,
        "config": config.to_json(),
        "seed": seed,
        "episode": len(rows),
        "agent": agent_state,
        "task": _encode_arrays(env_state),
        "rows": rows,
        "timing": timing,
        "chunks": chunks,
        "replay_transitions": len(replay),
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    artifacts.atomic_write_bytes(snap / "state.pt", buf.getvalue())


def has_snapshot(directory: Path) -> bool:
    return (directory / "snapshot" / "state.pt").exists()


def load_snapshot(directory: Path, config: RunConfig, replay) -> dict:
    """Refills ``replay`` from the snapshot's chunks; returns the rest of the saved state:
    ``agent`` (for ``DQNAgent.load_seed_state``), ``env`` (for ``repro.env.set_state``),
    ``rows`` and ``timing`` (the episode logs so far)."""
    snap = directory / "snapshot"
    state = _read_snapshot(snap)
    if state["config"] != config.to_json():
        raise artifacts.CorruptFileError(
            f"{snap / 'state.pt'}: snapshot was made with a different config; "
            f"delete {directory} to start this run again"
        )
    for chunk in state["chunks"]:
        path = snap / chunk["name"]
        try:
            data = path.read_bytes()
        except OSError as e:
            raise artifacts.CorruptFileError(f"{path}: missing replay chunk ({e})") from e
        if hashlib.sha256(data).hexdigest() != chunk["sha256"]:
            raise artifacts.CorruptFileError(f"{path}: replay chunk checksum mismatch")
        with np.load(io.BytesIO(data), allow_pickle=False) as arrays:
            replay.import_rows(chunk["start"], {n: arrays[n] for n in arrays.files})
    if len(replay) != state["replay_transitions"]:
        raise artifacts.CorruptFileError(f"{snap}: replay does not match the snapshot")
    return {
        "agent": state["agent"],
        "env": _decode_arrays(state["task"]),
        "rows": [tuple(r) for r in state["rows"]],
        "timing": [tuple(r) for r in state["timing"]],
    }


def _read_snapshot(snap: Path) -> dict:
    path = snap / "state.pt"
    try:
        state = torch.load(path, weights_only=True)
        if state.get("format") != SNAPSHOT_FORMAT:
            raise ValueError(f"unknown snapshot format {state.get('format')!r}")
        return state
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
