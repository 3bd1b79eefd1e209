"""One training run per seed, several seeds of one method in lockstep.

``train(config, seeds, out)`` trains ``config.method`` for every seed in ``seeds`` (skipping
finished runs, resuming unfinished ones from their snapshot) and writes, per seed, to
``<out>/<method>/seed<k>/``:

    episodes.csv          one row per episode (EPISODE_COLUMNS): Fig. 6 and Fig. 7 data;
                          a deterministic function of (config, seed)
    timing.csv            wall-clock seconds per episode (not deterministic, kept apart)
    checkpoint_<n>.pt     weights after n episodes, with config and versions
    eval_<n>.csv          the evaluation of those weights (repro.evaluate), paths_<n>.csv
    snapshot/             resume state every ``snapshot_every`` episodes (deleted at the end)
    manifest.json         written last: config, versions, checksums of every file above

Lockstep is only an execution detail: seeds share a batched forward/backward but no
parameters, RNG streams or replay, and each seed snapshots at its own episode boundaries.
"""

from __future__ import annotations

import hashlib
import io
import json
import platform
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from repro import artifacts
from repro import env as nav
from repro.agents.dqn import DQNAgent, NonFiniteError
from repro.agents.networks import StackedQNetwork
from repro.config import RunConfig, run_config_from_dict
from repro.evaluate import evaluate, make_cases

EPISODE_COLUMNS = [
    "episode",
    "env_steps",
    "sim_time_s",
    "total_reward",
    "mean_max_q",
    "goals_reached",
    "collided",
    "epsilon",
    "mean_loss",
]
TIMING_COLUMNS = ["episode", "wall_s"]
ENV_STREAM = 3
SNAPSHOT_FORMAT = 1
# Source files whose change can change a training result: their hash is the code version.
TRAINING_PATH = ["config.py", "train.py", "evaluate.py", "agents", "env"]


def run_dir(out: str | Path, method: str, seed: int) -> Path:
    return Path(out) / method / f"seed{seed}"


def env_seed(seed: int) -> int:
    return int(np.random.SeedSequence([seed, ENV_STREAM]).generate_state(1)[0])


def code_version() -> str:
    """sha256 over the training path's source files (config, agents, env, train, evaluate)."""
    root = Path(__file__).parent
    h = hashlib.sha256()
    for entry in TRAINING_PATH:
        paths = sorted((root / entry).rglob("*")) if (root / entry).is_dir() else [root / entry]
        for p in paths:
            if p.is_file() and p.suffix in (".py", ".xml"):
                h.update(str(p.relative_to(root)).encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:16]


# Hashed once, when training starts: the version of the code that actually runs, even if the
# files change on disk while a long grid is going.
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


# -- checkpoints: tensors + plain metadata, loaded with weights_only=True ---------------------
def save_checkpoint(
    path: Path, net: StackedQNetwork, k: int, config: RunConfig, seed: int, episode: int
) -> None:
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


def make_network(config: RunConfig, n_models: int) -> StackedQNetwork:
    a = config.agent
    gens = [torch.Generator().manual_seed(0) for _ in range(n_models)]
    return StackedQNetwork(a.network, nav.OBS_DIM, nav.NUM_ACTIONS, a.hidden, a.dropout, gens)


def single_model(net: StackedQNetwork, k: int, config: RunConfig) -> StackedQNetwork:
    one = make_network(config, 1).to(next(net.parameters()).device)
    one.load_model_state(0, net.model_state(k))
    return one


# -- per-seed run state -----------------------------------------------------------------------
@dataclass
class SeedRun:
    seed: int
    dir: Path
    env: object
    episode: int = 0  # episodes completed
    rows: list = field(default_factory=list)
    timing: list = field(default_factory=list)
    wall_offset: float = 0.0  # wall seconds spent before a resume
    # accumulators of the current episode
    reward: float = 0.0
    max_q: float = 0.0
    steps: int = 0
    loss_sum: float = 0.0
    loss_n: int = 0

    def reset_accumulators(self) -> None:
        self.reward = self.max_q = self.loss_sum = 0.0
        self.steps = self.loss_n = 0


def is_terminal(timestep, task) -> bool:
    """A true terminal (no bootstrap): the episode ended by a collision.

    Not ``discount == 0``: dm_control sets discount 1 whenever the step limit is reached, also
    when the robot collides on that very step. A time-limit truncation bootstraps.
    """
    return bool(timestep.last() and task.collided)


def is_finished(directory: Path) -> bool:
    return (directory / artifacts.MANIFEST).exists()


def train(
    config: RunConfig,
    seeds: list[int],
    out: str | Path,
    device: str = "cpu",
    progress: bool = True,
    on_episode=None,
) -> list[Path]:
    """Train (or resume, or skip) ``config.method`` for ``seeds``; return the run dirs.

    ``progress`` shows a tqdm bar; ``on_episode(method, seed, episode)``, if given, is
    called after every episode (the grid's progress display).
    """
    dirs = [run_dir(out, config.method, s) for s in seeds]
    todo = [(s, d) for s, d in zip(seeds, dirs, strict=True) if not is_finished(d)]
    if not todo:
        return dirs
    agent = DQNAgent(config.agent, [s for s, _ in todo], nav.OBS_DIM, nav.NUM_ACTIONS, device)
    task = config.task
    runs = []
    for k, (seed, d) in enumerate(todo):
        env = nav.load(
            task.stage, seed=env_seed(seed), time_limit=task.time_limit, **task.env_options()
        )
        run = SeedRun(seed=seed, dir=d, env=env)
        if (d / "snapshot" / "state.pt").exists():
            restore_snapshot(run, agent, k, config)
        else:
            d.mkdir(parents=True, exist_ok=True)
            artifacts.atomic_write_json(d / "config.json", config.to_dict())
        runs.append(run)
        agent.begin_episode(k, nav.flatten_observation(env.reset().observation))
    cases = make_cases(task, config.eval_episodes, config.eval_seed)

    bar = _progress_bar(config, runs, progress)
    start = time.perf_counter()
    failures: list[str] = []
    try:
        while runs:
            actions, max_q = agent.act()
            ended = []
            for k, run in enumerate(runs):
                ts = run.env.step(int(actions[k]))
                run.reward += ts.reward
                run.max_q += float(max_q[k])
                run.steps += 1
                terminal = is_terminal(ts, run.env.task)
                agent.observe(
                    k, int(actions[k]), ts.reward, terminal, nav.flatten_observation(ts.observation)
                )
                if ts.last():
                    ended.append(k)
            losses = agent.learn()
            for k, run in enumerate(runs):
                if not np.isnan(losses[k]):
                    run.loss_sum += float(losses[k])
                    run.loss_n += 1
            leaving = set()
            for k, why in agent.failed.items():
                failures.append(_fail_run(runs[k], config, why))
                leaving.add(k)
            for k in ended:
                if k in leaving:
                    continue
                run = runs[k]
                _end_episode(run, agent, k, config, cases, start)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(_recent(runs), refresh=False)
                if on_episode is not None:
                    on_episode(config.method, run.seed, run.episode)
                if run.episode >= config.episodes:
                    finish_run(run, config)
                    leaving.add(k)
                else:
                    agent.begin_episode(k, nav.flatten_observation(run.env.reset().observation))
            if leaving:
                keep = [k for k in range(len(runs)) if k not in leaving]
                agent.keep(keep)
                runs = [runs[k] for k in keep]
    finally:
        if bar is not None:
            bar.close()
    if failures:
        raise NonFiniteError("; ".join(failures))
    return dirs


def _fail_run(run: SeedRun, config: RunConfig, why: str) -> str:
    """Stop one seed: record why and where; its last good snapshot stays for inspection."""
    message = (
        f"{config.method} seed {run.seed}: {why} in episode {run.episode + 1}, "
        f"step {run.steps} (last snapshot kept in {run.dir / 'snapshot'})"
    )
    artifacts.atomic_write_json(
        run.dir / "failed.json",
        {"error": message, "episode": run.episode + 1, "step": run.steps},
    )
    return message


def _end_episode(run: SeedRun, agent: DQNAgent, k: int, config: RunConfig, cases, start) -> None:
    task = run.env.task
    run.episode += 1
    run.rows.append(
        (
            run.episode,
            int(agent.env_steps[k]),
            run.steps * nav.CONTROL_TIMESTEP,
            float(run.reward),
            run.max_q / run.steps,
            int(task.goals_reached),
            int(bool(task.collided)),
            float(agent.epsilon[k]),
            run.loss_sum / run.loss_n if run.loss_n else float("nan"),
        )
    )
    run.timing.append((run.episode, run.wall_offset + time.perf_counter() - start))
    run.reset_accumulators()
    agent.end_episode(k)
    if run.episode in config.checkpoints:
        name = f"checkpoint_{run.episode}.pt"
        save_checkpoint(run.dir / name, agent.online, k, config, run.seed, run.episode)
        one = single_model(agent.online, k, config)
        ((results, paths),) = evaluate(one, config.agent, config.task, cases, config.eval_seed)
        artifacts.atomic_write_csv(run.dir / f"eval_{run.episode}.csv", results)
        artifacts.atomic_write_csv(run.dir / f"paths_{run.episode}.csv", paths)
    if run.episode % config.snapshot_every == 0 and run.episode < config.episodes:
        write_logs(run)
        save_snapshot(run, agent, k, config)


def _recent(runs: list[SeedRun], window: int = 100) -> str:
    rows = [r for run in runs for r in run.rows[-window:]]
    if not rows:
        return ""
    return f"goal-reaching episodes (last {window}/seed): {np.mean([r[5] > 0 for r in rows]):.0%}"


def _progress_bar(config: RunConfig, runs: list[SeedRun], progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    total = config.episodes * len(runs)
    seeds = ",".join(str(r.seed) for r in runs)
    return tqdm(
        total=total,
        initial=sum(r.episode for r in runs),
        desc=f"{config.method} seeds {seeds}",
        unit="ep",
        dynamic_ncols=True,
        file=sys.stderr,
        leave=True,
    )


def write_logs(run: SeedRun) -> None:
    artifacts.atomic_write_csv(
        run.dir / "episodes.csv", pd.DataFrame(run.rows, columns=EPISODE_COLUMNS)
    )
    artifacts.atomic_write_csv(
        run.dir / "timing.csv", pd.DataFrame(run.timing, columns=TIMING_COLUMNS)
    )


def finish_run(run: SeedRun, config: RunConfig) -> None:
    write_logs(run)
    names = ["episodes.csv"] + [
        f"{kind}_{c}.{ext}"
        for c in config.checkpoints
        for kind, ext in (("eval", "csv"), ("paths", "csv"), ("checkpoint", "pt"))
    ]
    artifacts.write_manifest(
        run.dir,
        names,
        status="finished",
        method=config.method,
        seed=run.seed,
        config=config.to_dict(),
        versions=versions(),
        episodes=run.episode,
        wall_s=run.timing[-1][1],
    )
    shutil.rmtree(run.dir / "snapshot", ignore_errors=True)


# -- snapshots (resume) ------------------------------------------------------------------------
def save_snapshot(run: SeedRun, agent: DQNAgent, k: int, config: RunConfig) -> None:
    """Seed k's full state at an episode boundary: new replay rows as a chunk, then state.pt.

    state.pt is written last and names every chunk with its checksum, so a kill at any point
    leaves either the previous snapshot or the new one, never a mix.
    """
    snap = run.dir / "snapshot"
    snap.mkdir(parents=True, exist_ok=True)
    chunks = _read_snapshot(snap)["chunks"] if (snap / "state.pt").exists() else []
    replay = agent.replays[k]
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
        "seed": run.seed,
        "episode": run.episode,
        "agent": agent.seed_state(k),
        "task": _encode_arrays(nav.get_state(run.env)),
        "rows": run.rows,
        "timing": run.timing,
        "chunks": chunks,
        "replay_transitions": len(replay),
    }
    buf = io.BytesIO()
    torch.save(state, buf)
    artifacts.atomic_write_bytes(snap / "state.pt", buf.getvalue())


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


def _read_snapshot(snap: Path) -> dict:
    path = snap / "state.pt"
    try:
        state = torch.load(path, weights_only=True)
        if state.get("format") != SNAPSHOT_FORMAT:
            raise ValueError(f"unknown snapshot format {state.get('format')!r}")
        return state
    except Exception as e:
        raise artifacts.CorruptFileError(f"{path}: unreadable snapshot ({e})") from e


def restore_snapshot(run: SeedRun, agent: DQNAgent, k: int, config: RunConfig) -> None:
    snap = run.dir / "snapshot"
    state = _read_snapshot(snap)
    if state["config"] != config.to_json():
        raise artifacts.CorruptFileError(
            f"{snap / 'state.pt'}: snapshot was made with a different config; "
            f"delete {run.dir} to start this run again"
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
            agent.replays[k].import_rows(chunk["start"], {n: arrays[n] for n in arrays.files})
    if len(agent.replays[k]) != state["replay_transitions"]:
        raise artifacts.CorruptFileError(f"{snap}: replay does not match the snapshot")
    agent.load_seed_state(k, state["agent"])
    nav.set_state(run.env, _decode_arrays(state["task"]))
    run.episode = state["episode"]
    run.rows = [tuple(r) for r in state["rows"]]
    run.timing = [tuple(r) for r in state["timing"]]
    run.wall_offset = run.timing[-1][1] if run.timing else 0.0
