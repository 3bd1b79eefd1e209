"""Kill-safe resume, corrupt files, unsafe pickles, non-finite losses."""

import os
import pickle
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from cli_helpers import _cli

from repro import artifacts
from repro.agents.dqn import DQNAgent, NonFiniteError
from repro.config import make_run_config
from repro.runs import load_checkpoint, run_dir
from repro.train import train

ROOT = Path(__file__).resolve().parents[1]
ARGS = [
    "--checkpoints",
    "4,8",
    "--episodes",
    "8",
    "--eval-episodes",
    "3",
    "--snapshot-every",
    "2",
    "--no-progress",
]


@pytest.mark.parametrize("method", ["dqn", "dqn_gru_skip"])
def test_sigkill_at_a_random_point_then_resume_gives_identical_files(tmp_path, method):
    reference = tmp_path / "reference"
    cfg = make_run_config(method, episodes=8, checkpoints=(4, 8), eval_episodes=3, snapshot_every=2)
    (ref_dir,) = train(cfg, [0], reference, progress=False)

    out = tmp_path / "killed"
    snap = run_dir(out, method, 0) / "snapshot" / "state.pt"
    proc = _cli("train", "--method", method, "--seeds", "0", "--out", str(out), *ARGS)
    deadline = time.time() + 120
    while not snap.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    assert snap.exists(), "no snapshot was written before the run ended"
    delay = np.random.default_rng().uniform(0.0, 1.5)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Resume with the very same command.
    resumed = _cli("train", "--method", method, "--seeds", "0", "--out", str(out), *ARGS)
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err.decode()
    d = run_dir(out, method, 0)
    artifacts.verify_run(d)
    for name in ("episodes.csv", "eval_4.csv", "eval_8.csv", "paths_8.csv"):
        assert (d / name).read_bytes() == (ref_dir / name).read_bytes(), (name, delay)


def test_resume_in_process_matches_an_uninterrupted_run(tmp_path):
    cfg = make_run_config(
        "dqn_gru", episodes=6, checkpoints=(6,), eval_episodes=2, snapshot_every=3
    )
    (ref,) = train(cfg, [5], tmp_path / "ref", progress=False)
    # Stop right after the snapshot at episode 3 by training a 3-episode prefix... simulated by
    # raising from the progress callback once the snapshot exists.
    out = tmp_path / "cut"

    class Stop(Exception):
        pass

    def stop_after_snapshot(method, seed, episode):
        if episode == 4:
            raise Stop

    with pytest.raises(Stop):
        train(cfg, [5], out, progress=False, on_episode=stop_after_snapshot)
    assert not (run_dir(out, "dqn_gru", 5) / "manifest.json").exists()
    (d,) = train(cfg, [5], out, progress=False)
    assert (d / "episodes.csv").read_bytes() == (ref / "episodes.csv").read_bytes()
    assert (d / "eval_6.csv").read_bytes() == (ref / "eval_6.csv").read_bytes()


def test_a_corrupt_snapshot_is_reported_with_its_path(tmp_path):
    cfg = _interrupted_run(tmp_path)
    state = run_dir(tmp_path, "dqn", 0) / "snapshot" / "state.pt"
    data = state.read_bytes()
    state.write_bytes(data[: len(data) // 2])  # as an old, unsafe writer might leave it
    with pytest.raises(artifacts.CorruptFileError, match=str(state)):
        train(cfg, [0], tmp_path, progress=False)


def test_a_tampered_replay_chunk_is_detected(tmp_path):
    cfg = _interrupted_run(tmp_path)
    (chunk,) = (run_dir(tmp_path, "dqn", 0) / "snapshot").glob("replay_*.npz")
    raw = bytearray(chunk.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    chunk.write_bytes(bytes(raw))
    with pytest.raises(artifacts.CorruptFileError, match="checksum"):
        train(cfg, [0], tmp_path, progress=False)


def _interrupted_run(out):
    """A dqn run stopped in its third episode, with a snapshot from episode 2."""
    cfg = make_run_config("dqn", episodes=6, checkpoints=(6,), eval_episodes=2, snapshot_every=2)

    def stop(method, seed, episode):
        if episode == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, [0], out, progress=False, on_episode=stop)
    return cfg


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_crafted_pickle_checkpoint_is_refused_without_running_code(tmp_path):
    marker = tmp_path / "pwned"
    bad = tmp_path / "checkpoint_10.pt"
    with open(bad, "wb") as f:
        pickle.dump({"model": _Payload(marker), "metadata": {}}, f)
    with pytest.raises(artifacts.CorruptFileError, match="not a valid checkpoint"):
        load_checkpoint(bad)
    assert not marker.exists()
    # torch.save'd payloads are refused too
    torch.save({"model": _Payload(marker)}, bad)
    with pytest.raises(artifacts.CorruptFileError):
        load_checkpoint(bad)
    assert not marker.exists()


def test_non_finite_loss_stops_that_seed_only(tmp_path, monkeypatch):
    cfg = make_run_config("dqn", episodes=4, checkpoints=(4,), eval_episodes=2, snapshot_every=1)
    (alone,) = train(cfg, [0], tmp_path / "alone", progress=False)

    original = DQNAgent.learn
    snapshot = run_dir(tmp_path / "pair", "dqn", 1) / "snapshot" / "state.pt"

    def poisoned(self):
        # poison seed 1 once it has a snapshot to fall back on
        if snapshot.exists() and 1 in self.seeds:
            with torch.no_grad():
                self.online.w3[self.seeds.index(1)] = float("nan")
        return original(self)

    monkeypatch.setattr(DQNAgent, "learn", poisoned)
    with pytest.raises(NonFiniteError, match=r"dqn seed 1: non-finite .* episode \d+, step \d+"):
        train(cfg, [0, 1], tmp_path / "pair", progress=False)
    d0, d1 = run_dir(tmp_path / "pair", "dqn", 0), run_dir(tmp_path / "pair", "dqn", 1)
    # seed 0 finished exactly as if alone; seed 1 stopped with its last snapshot kept
    assert (d0 / "episodes.csv").read_bytes() == (alone / "episodes.csv").read_bytes()
    assert not (d1 / "manifest.json").exists()
    assert (d1 / "failed.json").exists() and (d1 / "snapshot" / "state.pt").exists()
