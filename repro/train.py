"""The training loop: Algorithm 1 for one method and several seeds in lockstep.

``train(config, seeds, out)`` trains ``config.method`` for every seed in ``seeds`` (skipping
finished runs, resuming unfinished ones from their snapshot) into ``<out>/<method>/seed<k>/``
(the files are described in ``repro.runs``).

Lockstep is only an execution detail: seeds share a batched forward/backward but no
parameters, RNG streams or replay, and each seed logs, checkpoints, evaluates and snapshots
at its own episode boundaries. The numbers in comments are Algorithm 1's lines
(``repro.agents.dqn`` maps each to the agent's code).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from repro import artifacts, layout, lifecycle, runs
from repro import env as nav
from repro.agents.dqn import DQNAgent, NonFiniteError
from repro.agents.update import BACKENDS
from repro.config import ConfigError, RunConfig
from repro.evaluate import evaluate_model, make_cases
from repro.schema import summarize_evaluation

ENV_STREAM = 3  # SeedSequence stream of the training env (the agent's are 1 and 2)


def env_seed(seed: int) -> int:
    return int(np.random.SeedSequence([seed, ENV_STREAM]).generate_state(1)[0])


def training_env(config: RunConfig, seed: int):
    """The env seed ``seed`` of ``config`` trains in (its own stream, the config's task)."""
    task = config.task
    return nav.load(
        task.stage, seed=env_seed(seed), time_limit=task.time_limit, **task.env_options()
    )


@dataclass
class SeedRun:
    """One seed's run: its env, directory, logs so far and the current episode's sums."""

    seed: int
    dir: Path
    env: object
    rows: list = field(default_factory=list)  # episodes.csv rows so far
    timing: list = field(default_factory=list)  # timing.csv rows so far
    wall_offset: float = 0.0  # wall seconds spent before a resume
    written: dict = field(default_factory=dict)  # {checkpoint file: sha256} as written
    reward: float = 0.0
    max_q: float = 0.0
    steps: int = 0
    loss_sum: float = 0.0
    loss_n: int = 0

    @property
    def episode(self) -> int:
        """Episodes completed."""
        return len(self.rows)

    def reset_sums(self) -> None:
        self.reward = self.max_q = self.loss_sum = 0.0
        self.steps = self.loss_n = 0


def train(
    config: RunConfig,
    seeds: list[int],
    out: str | Path,
    device: str = "cpu",
    progress: bool = True,
    on_episode=None,
    update: str = "autograd",
    force_restart: bool = False,
    tensorboard: str | Path | None = None,
) -> list[Path]:
    """Train (or resume, or skip) ``config.method`` for ``seeds``; return the run dirs.

    ``progress`` shows a tqdm bar; ``on_episode(method, seed, episode)``, if given, is
    called after every episode (the grid's progress display). ``update`` is the gradient
    step's implementation (``repro.agents.update``: "autograd", the default, "fused",
    "flat" or "auto"); the manifest
    records it, since the two round differently. Each run directory is locked
    (``runs.RunLock``) while it trains, and a run on disk of another config or numerics version
    raises ``runs.RunConflict`` unless ``force_restart`` (which moves it aside).
    ``tensorboard``, a directory, also writes each episode's and evaluation's scalars there
    live (``repro.tensorboard_log.LiveScalars``), for the runs that train now.
    """
    if update not in BACKENDS:
        raise ConfigError(f"the gradient step must be one of {', '.join(BACKENDS)}, got {update!r}")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds must be distinct, got {list(seeds)}")
    dirs = [runs.run_dir(out, config.method, s) for s in seeds]
    locks: list[runs.RunLock] = []
    try:
        todo = []
        for s, d in zip(seeds, dirs, strict=True):
            lock = runs.RunLock(d).acquire() if d.exists() else None
            if lock is not None:
                locks.append(lock)
            status = runs.check_run(d, config, force_restart)
            if lock is not None and (status == "finished" or not lock.path.exists()):
                lock.release()  # skipped, or moved aside (with its lock file)
                locks.remove(lock)
                lock = None
            if status == "finished":
                continue
            if lock is None:
                locks.append(runs.RunLock(d).acquire())
            todo.append((s, d))
        if todo:
            with lifecycle.deferred():  # a stop signal waits for the next step boundary
                _train(config, todo, device, progress, on_episode, update, tensorboard)
    finally:
        for lock in locks:
            lock.release()
    return dirs


def _train(
    config: RunConfig, todo, device, progress, on_episode, update: str, tensorboard=None
) -> None:
    """The loop of ``train`` for the runs ``todo`` [(seed, directory)], locked by the caller."""
    # 1-2: replay memories and Q-networks, one per seed.
    agent = DQNAgent(
        config.agent, [s for s, _ in todo], nav.OBS_DIM, nav.NUM_ACTIONS, device, update
    )
    cases = make_cases(config.eval_episodes, config.eval_seed)
    batch = [_start_run(config, agent, k, seed, d, cases) for k, (seed, d) in enumerate(todo)]
    bar = _progress_bar(config, batch, progress)
    scalars = None
    if tensorboard is not None:
        from repro.tensorboard_log import LiveScalars

        scalars = LiveScalars(tensorboard, [d for _, d in todo])
    start = time.perf_counter()
    failures: list[str] = []

    def where() -> str:
        return f"episode {min(run.episode for run in batch) + 1}" if batch else ""

    try:
        while batch:  # 3-5: every seed steps once per pass; episodes end at their own times
            lifecycle.check(where)  # a stop signal ends the run here, between two steps
            actions, max_q = agent.act()  # 6-8
            ended = []
            for k, run in enumerate(batch):  # 9-11: execute, observe, store
                ts = run.env.step(int(actions[k]))
                run.reward += ts.reward
                run.max_q += float(max_q[k])
                run.steps += 1
                # A collision is the only true terminal (discount 0, no bootstrap); the time
                # limit truncates (discount 1) and bootstraps.
                terminal = ts.last() and ts.discount == 0.0
                obs = nav.flatten_observation(ts.observation)
                agent.observe(k, int(actions[k]), ts.reward, terminal, obs)
                if ts.last():
                    ended.append(k)
            losses = agent.learn()  # 12-14
            for k, run in enumerate(batch):
                if not np.isnan(losses[k]):
                    run.loss_sum += float(losses[k])
                    run.loss_n += 1
            leaving = set()
            for k, why in agent.failed.items():
                failures.append(_fail_run(batch[k], config, why))
                leaving.add(k)
            for k in ended:
                if k in leaving:
                    continue
                run = batch[k]
                evaluation = _end_episode(run, agent, k, config, cases, start)
                if scalars is not None:
                    scalars.episode(run.dir, run.rows[-1])
                    if evaluation is not None:
                        scalars.evaluation(run.dir, run.episode, summarize_evaluation(evaluation))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(_recent(batch), refresh=False)
                if on_episode is not None:
                    on_episode(config.method, run.seed, run.episode)
                if run.episode >= config.episodes:
                    runs.finish(
                        run.dir,
                        config,
                        run.seed,
                        run.rows,
                        run.timing,
                        agent.update.info,
                        run.written,
                    )
                    leaving.add(k)
                else:
                    agent.begin_episode(k, nav.flatten_observation(run.env.reset().observation))
            if leaving:
                agent.drop(sorted(leaving))
                batch = [run for k, run in enumerate(batch) if k not in leaving]
    finally:
        if bar is not None:
            bar.close()
        if scalars is not None:
            scalars.close()
    if failures:
        raise NonFiniteError("; ".join(failures))


def _start_run(config: RunConfig, agent: DQNAgent, k: int, seed: int, directory: Path, cases):
    """Seed k's env and run state: resumed from its snapshot (its files checked against
    the snapshot's record, a lost evaluation recomputed from its checkpoint), or new."""
    env = training_env(config, seed)
    run = SeedRun(seed=seed, dir=directory, env=env)
    if runs.has_snapshot(directory):
        state = runs.load_snapshot(directory, config, agent.replays[k], agent.update.info)
        try:  # a state.pt of the right checksum but not of this run (e.g. re-signed by hand)
            agent.load_seed_state(k, state["agent"])
            nav.set_state(env, state["env"])
        except (ValueError, KeyError, TypeError, IndexError, RuntimeError) as e:
            where = runs.snapshot_dir(directory) / "state.pt"
            raise artifacts.CorruptFileError(f"{where}: not a state of this run ({e})") from e
        run.rows, run.timing, run.written = state["rows"], state["timing"], state["files"]
        run.wall_offset = run.timing[-1][1] if run.timing else 0.0
        _recompute_lost_evaluations(run, config, cases, str(agent.device))
    else:
        directory.mkdir(parents=True, exist_ok=True)
        artifacts.atomic_write_json(directory / layout.CONFIG, config.to_dict())
    agent.begin_episode(k, nav.flatten_observation(env.reset().observation))  # 4
    return run


def _recompute_lost_evaluations(run: SeedRun, config: RunConfig, cases, device: str) -> None:
    """Check a resumed run's recorded files; an evaluation lost since it was recorded is
    computed again from its (checked) checkpoint, on the training device as at first."""
    where = str(runs.snapshot_dir(run.dir) / "state.pt")
    for episode in runs.check_written(run.dir, run.written, where):
        _, net, _ = runs.load_run_checkpoint(run.dir, episode, device=device)
        results, paths = evaluate_model(net, config, cases)
        run.written.update(runs.write_evaluation(run.dir, episode, results, paths))


def _end_episode(run: SeedRun, agent: DQNAgent, k: int, config: RunConfig, cases, start):
    """Log the episode, decay epsilon; checkpoint + evaluate, snapshot when due. Returns the
    evaluation's per-case results when one was made, else None."""
    task = run.env.task
    run.rows.append(
        {
            "episode": run.episode + 1,
            "env_steps": int(agent.env_steps[k]),
            "sim_time_s": run.env.elapsed_time(),  # simulated seconds, latency included
            "total_reward": float(run.reward),
            "mean_max_q": run.max_q / run.steps,
            "goals_reached": int(task.goals_reached),
            "collided": int(bool(task.collided)),
            "epsilon": float(agent.epsilon[k]),
            "mean_loss": run.loss_sum / run.loss_n if run.loss_n else float("nan"),
        }
    )
    run.timing.append((run.episode, run.wall_offset + time.perf_counter() - start))
    run.reset_sums()
    agent.end_episode(k)
    results = None
    if run.episode in config.checkpoints:
        path = layout.checkpoint_path(run.dir, run.episode)
        run.written[path.name] = runs.save_checkpoint(
            path, agent.online, k, config, run.seed, run.episode
        )
        try:
            results, paths = evaluate_model(agent.online.copy_models([k]), config, cases)
        except lifecycle.Interrupted as e:  # the resume starts from the last snapshot
            raise lifecycle.Interrupted(e.signum, f"episode {run.episode} ({e.where})") from None
        run.written.update(runs.write_evaluation(run.dir, run.episode, results, paths))
    if run.episode % config.snapshot_every == 0 and run.episode < config.episodes:
        runs.write_logs(run.dir, run.rows, run.timing)
        runs.save_snapshot(
            run.dir,
            config,
            run.seed,
            agent.seed_state(k),
            agent.replays[k],
            nav.get_state(run.env),
            run.rows,
            run.timing,
            agent.update.info,
            run.written,
        )
    return results


def _fail_run(run: SeedRun, config: RunConfig, why: str) -> str:
    """Stop one seed: record why and where; its last good snapshot stays for inspection."""
    kept = (
        f"last snapshot kept in {run.dir / 'snapshot'}"
        if runs.has_snapshot(run.dir)
        else "no snapshot yet"
    )
    message = (
        f"{config.method} seed {run.seed}: {why} in episode {run.episode + 1}, "
        f"step {run.steps} ({kept})"
    )
    artifacts.atomic_write_json(
        run.dir / "failed.json",
        {"error": message, "episode": run.episode + 1, "step": run.steps},
    )
    return message


def _recent(batch: list[SeedRun], window: int = 100) -> str:
    rows = [r for run in batch for r in run.rows[-window:]]
    if not rows:
        return ""
    reaching = np.mean([r["goals_reached"] > 0 for r in rows])
    return f"goal-reaching episodes (last {window}/seed): {reaching:.0%}"


def _progress_bar(config: RunConfig, batch: list[SeedRun], progress: bool):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(
        total=config.episodes * len(batch),
        initial=sum(r.episode for r in batch),
        desc=f"{config.method} seeds {','.join(str(r.seed) for r in batch)}",
        unit="ep",
        dynamic_ncols=True,
        file=sys.stderr,
        leave=True,
    )
