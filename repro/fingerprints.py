"""Pinned fingerprints: the guard that the code computes what the committed results say.

A fingerprint is the sha256 of what a tiny run writes, one per (training regime, method,
update path), plus one evaluation of the heading rule per regime. The tiny run is sized to
touch every piece of the training path in a few hundred steps: learning starts, target
syncs, epsilon draws and greedy decisions, skip decisions, collisions and goals, a snapshot
and a resume from it (the run is stopped after its snapshot and trained again), a checkpoint
and its evaluation. Two seeds train in lockstep, so the batched paths and a seed leaving the
batch are covered too. It uses the methods' own configs; only the run's length, the target
sync interval and the evaluation's size are shortened, so that a change of any other default
(gamma, the learning rate, a reward constant, the physics) moves the pins.

What is hashed (``COMPONENTS``): ``episodes.csv``; the evaluation and its paths; the
checkpoint's tensors (not its metadata, which names the source hash); the replay memory's
rows as the snapshot stores them. The heading rule's entry hashes its evaluation and paths.

    python -m repro fingerprints            # compare with tests/fingerprints.json
    python -m repro fingerprints --write    # (re)write this platform's pins

The pins are keyed by ``repro.numerics.platform_key()``; ``tests/test_fingerprints.py``
runs the comparison in ``make test`` and skips, saying how to add the key, on a platform
with no pins.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import hashlib
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from repro import layout, numerics

PINS = Path("tests") / "fingerprints.json"
PINS_FORMAT = 1

# The training regimes of the committed grids, and stage 2 of the loop (the next grid).
REGIMES = {
    "ideal-stage1": {"stage": 1},
    "ros_gazebo-stage1": {"profile": "ros_gazebo", "stage": 1},
    "ros_gazebo-stage2": {"profile": "ros_gazebo", "stage": 2},
    "ros_gazebo-stage3": {"profile": "ros_gazebo", "stage": 3},
}
UPDATES = ("autograd", "auto")
# Learning rules besides the paper's (repro.config.LEARNERS), pinned where their screen runs.
# Their step is autograd only; their online-target phase is shortened like the target sync.
LEARNER_ENTRIES = {"robotis": ("ros_gazebo-stage1", ("dqn", "dqn_gru", "dqn_gru_skip"))}
LEARNER_TINY = {"robotis": {"agent": {"online_targets_steps": 100}}}
SEEDS = (0, 1)
EPISODES = 6
SNAPSHOT_AT = 3  # the run stops once every seed has snapshotted here, then resumes
TINY = {
    "episodes": EPISODES,
    "checkpoints": [EPISODES],
    "eval_episodes": 2,
    "snapshot_every": SNAPSHOT_AT,
    "agent": {"target_update_steps": 100},  # several syncs in a few hundred steps
}
HEADING_RULE_CASES = 5
COMPONENTS = ("episodes", "evaluation", "checkpoint", "replay")
SHOWN = 6  # differing entries named in the failure message

REMEDY = (
    "If the change is meant to compute differently, bump NUMERICS in repro/numerics.py, "
    "rewrite the pins (python -m repro fingerprints --write) and retrain the committed grids "
    "(tests/test_committed_results.py then names every stale run). If it is not meant, it is "
    "a bug: a result is identified by what the code computes."
)


def methods() -> tuple[str, ...]:
    from repro.config import METHODS

    return tuple(METHODS)


def entries() -> list[tuple]:
    """(regime, method, update, learner) of every pinned entry; the heading rule's update
    is None."""
    out = [(r, m, u, "paper") for r in REGIMES for u in UPDATES for m in methods()]
    for learner, (regime, names) in LEARNER_ENTRIES.items():
        out += [(regime, m, "autograd", learner) for m in names]
    return out + [(r, "heading_rule", None, "paper") for r in REGIMES]


def entry_name(regime: str, method: str, update: str | None, learner: str = "paper") -> str:
    """'<regime>[/<learner>]/<method>[/<update>]' (the paper's learner is not named)."""
    return "/".join(
        p for p in (regime, learner if learner != "paper" else None, method, update) if p
    )


# -- hashing ----------------------------------------------------------------------------------
def _hash_arrays(h, arrays: dict) -> None:
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(a.tobytes())


def _hash_files(paths: list[Path]) -> str:
    h = hashlib.sha256()
    for p in paths:
        h.update(p.name.encode() + b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()


def _hash_checkpoints(paths: list[Path]) -> str:
    import torch

    h = hashlib.sha256()
    for p in paths:
        model = torch.load(p, map_location="cpu", weights_only=True)["model"]
        _hash_arrays(h, {k: v.detach().cpu().numpy() for k, v in model.items()})
    return h.hexdigest()


def _hash_replays(snapshots: list[Path]) -> str:
    h = hashlib.sha256()
    for snap in snapshots:
        for chunk in sorted(snap.glob("replay_*.npz")):
            h.update(chunk.name.encode())
            with np.load(chunk, allow_pickle=False) as arrays:
                _hash_arrays(h, {n: arrays[n] for n in arrays.files})
    return h.hexdigest()


# -- the tiny runs ----------------------------------------------------------------------------
class _Pause(Exception):
    """Raised from the episode callback once every seed has a snapshot: the run stops."""


def tiny_config(regime: str, method: str, learner: str = "paper"):
    from repro.config import make_run_config

    options = json.loads(json.dumps(TINY))
    for part, fields in LEARNER_TINY.get(learner, {}).items():
        options[part] = {**options.get(part, {}), **fields}
    options["task"] = {**options.get("task", {}), **REGIMES[regime]}
    if learner != "paper":
        options["learner"] = learner
    return make_run_config(method, **options)


def run_entry(regime: str, method: str, update: str, learner: str = "paper") -> dict:
    """Train the tiny run, stop it after its snapshot, resume it to the end; its hashes and
    what it exercised (``coverage``: goals, collisions, resumed)."""
    import pandas as pd

    from repro.runs import run_dir
    from repro.train import train

    config = tiny_config(regime, method, learner)
    with tempfile.TemporaryDirectory(prefix="repro-fingerprint-") as tmp:
        dirs = [run_dir(tmp, method, s) for s in SEEDS]
        done: dict[int, int] = {}

        def pause(_method, seed, episode):
            done[seed] = episode
            if len(done) == len(SEEDS) and min(done.values()) >= SNAPSHOT_AT:
                raise _Pause

        try:
            train(config, list(SEEDS), tmp, progress=False, on_episode=pause, update=update)
            raise RuntimeError("the tiny run finished without stopping at its snapshot")
        except _Pause:
            pass
        replay = _hash_replays([d / layout.SNAPSHOT for d in dirs])
        train(config, list(SEEDS), tmp, progress=False, update=update)
        episodes = [pd.read_csv(d / layout.EPISODES) for d in dirs]
        hashes = {
            "episodes": _hash_files([d / layout.EPISODES for d in dirs]),
            "evaluation": _hash_files(
                [f(d, EPISODES) for d in dirs for f in (layout.eval_path, layout.paths_path)]
            ),
            "checkpoint": _hash_checkpoints([layout.checkpoint_path(d, EPISODES) for d in dirs]),
            "replay": replay,
        }
        coverage = {
            "goals": int(sum(e["goals_reached"].sum() for e in episodes)),
            "collisions": int(sum(e["collided"].sum() for e in episodes)),
            "env_steps": int(sum(e["env_steps"].iloc[-1] for e in episodes)),
        }
    return {"hashes": hashes, "coverage": coverage}


def heading_rule_entry(regime: str) -> dict:
    from repro.agents.policy import HeadingRule
    from repro.config import EVAL_SEED, TaskConfig
    from repro.evaluate import evaluate, make_cases

    task = TaskConfig(**REGIMES[regime])
    cases = make_cases(HEADING_RULE_CASES, EVAL_SEED)
    results, paths = evaluate(HeadingRule(1), task, cases, EVAL_SEED)
    h = hashlib.sha256()
    for frame in (results, paths):
        h.update(frame.to_csv(index=False, float_format="%.10g", lineterminator="\n").encode())
    return {
        "hashes": {"evaluation": h.hexdigest()},
        "coverage": {"goals": int(results["success"].sum())},
    }


def _compute(task: tuple) -> tuple[str, dict]:
    regime, method, update, learner = task
    start = time.perf_counter()
    if update is None:
        out = heading_rule_entry(regime)
    else:
        out = run_entry(regime, method, update, learner)
    out["seconds"] = round(time.perf_counter() - start, 2)
    return entry_name(*task), out


def _compute_group(tasks: list[tuple]) -> list[tuple[str, dict]]:
    import torch

    torch.set_num_threads(1)  # as every grid worker trains
    return [_compute(t) for t in tasks]


def compute(selected: list[tuple] | None = None, jobs: int = 2) -> dict[str, dict]:
    """Every entry's hashes and coverage. With ``jobs`` >= 2, two processes: one runs the
    compiled update path's entries (it compiles each network's step once, its long pole),
    the other everything else."""
    tasks = entries() if selected is None else selected
    if jobs <= 1:
        return dict(_compute_group(tasks))
    groups = [[t for t in tasks if t[2] == "auto"], [t for t in tasks if t[2] != "auto"]]
    ctx = mp.get_context("spawn")  # fresh interpreters: no state of the caller's torch
    with concurrent.futures.ProcessPoolExecutor(2, ctx) as ex:
        results = list(ex.map(_compute_group, [g for g in groups if g]))
    return dict(item for group in results for item in group)


# -- pins -------------------------------------------------------------------------------------
def read_pins(path: Path = PINS) -> dict:
    path = Path(path)
    if not path.exists():
        return {"format": PINS_FORMAT, "numerics": numerics.NUMERICS, "platforms": {}}
    pins = json.loads(path.read_text())
    if pins.get("format") != PINS_FORMAT:
        raise ValueError(f"{path}: pins format {pins.get('format')!r}, expected {PINS_FORMAT}")
    return pins


def differences(pinned: dict, computed: dict) -> list[str]:
    """One line per entry whose hashes differ from its pins (naming the components), or that
    is pinned but not computed, or computed but not pinned."""
    out = []
    for name in sorted(set(pinned) | set(computed)):
        if name not in computed:
            out.append(f"{name}: pinned, not computed")
        elif name not in pinned:
            out.append(f"{name}: computed, not pinned")
        else:
            a, b = pinned[name], computed[name]["hashes"]
            moved = [c for c in sorted(set(a) | set(b)) if a.get(c) != b.get(c)]
            if moved:
                out.append(f"{name}: {', '.join(moved)} differ")
    return out


def uncovered(computed: dict) -> list[str]:
    """Entries whose tiny run did not exercise what it must: a collision everywhere, a goal
    where the stage allows one within the run (every training run and heading-rule
    evaluation here)."""
    out = []
    for name, result in sorted(computed.items()):
        cov = result["coverage"]
        if cov.get("goals", 0) < 1:
            out.append(f"{name}: no goal reached")
        if "collisions" in cov and cov["collisions"] < 1:
            out.append(f"{name}: no collision")
    return out


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "repro"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        return out.stdout.strip() + ("+changes" if dirty else "") if out.returncode == 0 else "?"
    except (OSError, subprocess.SubprocessError):
        return "?"


def write_pins(computed: dict, path: Path = PINS, written_by: str | None = None) -> dict:
    """This platform's pins become ``computed``; its ``history`` records which commit
    added or changed which entries (a new method or option adds entries and changes none)."""
    pins = read_pins(path)
    if pins.get("numerics") != numerics.NUMERICS:
        pins["platforms"] = {}  # a numerics bump: pins of the old version are void everywhere
    pins["numerics"] = numerics.NUMERICS
    old = pins["platforms"].get(numerics.platform_key(), {})
    before = old.get("entries", {})
    history = old.get("history") or (
        [{"written_by": old["written_by"], "added": len(before)}] if "written_by" in old else []
    )
    entries = {n: r["hashes"] for n, r in sorted(computed.items())}
    change = {
        "written_by": written_by or _commit(),
        "added": sorted(set(entries) - set(before)),
        "changed": sorted(n for n in entries if n in before and before[n] != entries[n]),
        "removed": sorted(set(before) - set(entries)),
    }
    pins["platforms"][numerics.platform_key()] = {
        "fields": numerics.platform_fields(),
        "history": history + [{k: v for k, v in change.items() if v}],
        "entries": entries,
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(pins, indent=1, sort_keys=True) + "\n")
    return pins


def check(pins: dict, computed: dict) -> list[str]:
    """The problems of ``computed`` against this platform's pins, with the remedy."""
    if pins.get("numerics") != numerics.NUMERICS:
        return [
            f"the pins are of numerics {pins.get('numerics')}, the code declares "
            f"{numerics.NUMERICS}: rewrite them (python -m repro fingerprints --write)"
        ]
    platform = pins["platforms"].get(numerics.platform_key())
    if platform is None:
        return [f"no pins for this platform ({numerics.platform_key()})"]
    diff = differences(platform["entries"], computed)
    if diff:
        shown = "; ".join(diff[:SHOWN]) + (
            f"; and {len(diff) - SHOWN} more" if len(diff) > SHOWN else ""
        )
        return [
            f"{len(diff)} of {len(platform['entries'])} fingerprints differ from the pins "
            f"(numerics {numerics.NUMERICS}): {shown}. {REMEDY}"
        ]
    return []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``python -m repro fingerprints`` (and of this module run alone)."""
    parser.add_argument("--write", action="store_true", help="(re)write this platform's pins")
    parser.add_argument("--pins", type=Path, default=PINS, help=f"pins file (default {PINS})")
    parser.add_argument("--jobs", type=int, choices=(1, 2), default=2, help="processes")
    parser.add_argument("--written-by", help="the commit the pins name (default: git's HEAD)")


def run(args: argparse.Namespace) -> int:
    """Compute every fingerprint; compare with the pins, or write them (``--write``).
    0 when they match (or were written), 1 when they differ, 2 for unreadable pins."""
    try:
        pins = read_pins(args.pins)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    computed = compute(jobs=args.jobs)
    wall = time.perf_counter() - start
    print(f"{len(computed)} fingerprints in {wall:.1f} s ({numerics.platform_key()})")
    if gaps := uncovered(computed):
        print("error: tiny runs miss what they must exercise: " + "; ".join(gaps), file=sys.stderr)
        return 1
    if args.write:
        write_pins(computed, args.pins, args.written_by)
        print(f"wrote {args.pins} (numerics {numerics.NUMERICS})")
        return 0
    problems = check(pins, computed)
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if not problems:
        print(f"all {len(computed)} match the pins (numerics {numerics.NUMERICS})")
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="repro fingerprints", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
