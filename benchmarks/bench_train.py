"""Training throughput: each method with 1 seed and 5 seeds in lockstep, against
Stable-Baselines3 DQN with the same settings on the same task, and the projected wall time
of the default grid.

Run: make bench   (or .venv/bin/python -m pytest benchmarks --benchmark-enable -s)

A figure is env steps per second including one gradient step per env step (Algorithm 1),
action selection, replay sampling and logging: the real ``repro.train.train`` on a short
run (episodes are short early on, which does not change the per-step cost). Lockstep
figures are given per seed (seed-steps/s) and in total.
"""

import math
import tempfile
import time

import pandas as pd
import pytest
import torch

from benchmarks.conftest import FINAL, NOTES, RESULTS
from repro.config import METHODS, make_run_config
from repro.grid import FIXED_MS, PER_SEED_MS, Job, _schedule
from repro.schema import PAPER_METHODS
from repro.train import train

EPISODES = 6
_PER_STEP_MS: dict[tuple[str, int], float] = {}


def _train_rate(method: str, seeds: list[int], update: str = "autograd", episodes=EPISODES):
    """Seed-steps per second of a short real training run."""
    torch.set_num_threads(1)
    cfg = make_run_config(
        method, episodes=episodes, checkpoints=(episodes,), eval_episodes=1, snapshot_every=1000
    )
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        dirs = train(cfg, seeds, out, progress=False, update=update)
        elapsed = time.perf_counter() - start
        steps = sum(int(pd.read_csv(d / "episodes.csv")["env_steps"].iloc[-1]) for d in dirs)
    return steps / elapsed


@pytest.mark.parametrize("n_seeds", [1, 5])
@pytest.mark.parametrize("method", PAPER_METHODS)
def test_training_throughput(benchmark, method, n_seeds):
    seeds = list(range(n_seeds))
    rate = benchmark.pedantic(_train_rate, args=(method, seeds), rounds=1, iterations=1)
    label = f"train {method}, {n_seeds} seed{'s' if n_seeds > 1 else ''}"
    if n_seeds == 1:
        RESULTS[label] = rate
    else:
        RESULTS[label + " (per seed)"] = rate / n_seeds
        RESULTS[label + " (total)"] = rate
    _PER_STEP_MS[(method, n_seeds)] = 1000.0 * n_seeds / rate  # ms per lockstep step


def _sb3_rate(steps: int) -> float:
    sb3 = pytest.importorskip("stable_baselines3")
    from repro.env import make_gym

    torch.set_num_threads(1)
    cfg = METHODS["dqn"]
    model = sb3.DQN(
        "MlpPolicy",
        make_gym(stage=1, seed=0),
        learning_rate=cfg.learning_rate,
        buffer_size=cfg.replay_capacity,
        learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size,
        gamma=cfg.gamma,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=cfg.target_update_steps,
        exploration_fraction=0.5,
        policy_kwargs={
            "net_arch": [cfg.hidden, cfg.hidden],
            "optimizer_class": torch.optim.RMSprop,
            "optimizer_kwargs": {"alpha": cfg.rmsprop_rho, "eps": cfg.rmsprop_eps},
        },
        seed=0,
        device="cpu",
        verbose=0,
    )
    model.learn(total_timesteps=200)  # warm-up: allocation, first updates
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - start)


def test_sb3_dqn_same_settings(benchmark):
    rate = benchmark.pedantic(_sb3_rate, args=(2000,), rounds=1, iterations=1)
    RESULTS["Stable-Baselines3 DQN, 1 seed"] = rate


_STEP_SPEEDUP: dict[str, float] = {}  # method -> training step speedup of update="auto"


@pytest.mark.parametrize("method", ["dqn_gru", "dqn"])
def test_training_step_speedup(benchmark, method):
    """The whole training step with the fused, compiled update ("auto") against the autograd
    reference, 5 seeds in lockstep, interleaved in one process (after a compile warm-up)."""
    seeds = list(range(5))
    _train_rate(method, seeds, "auto", episodes=1)  # compile (or load the cache) first

    def rounds():
        ref, new = [], []
        for _ in range(2):
            ref.append(_train_rate(method, seeds, "autograd"))
            new.append(_train_rate(method, seeds, "auto"))
        return max(new) / max(ref)  # best round of each, as every figure here

    ratio = benchmark.pedantic(rounds, rounds=1, iterations=1)
    _STEP_SPEEDUP[method] = ratio
    if method == "dqn_gru":
        FINAL.insert(0, f"training step speedup vs reference (dqn_gru, 5 seeds): {ratio:.2f}x")
    else:
        NOTES.append(f"training step speedup vs reference (dqn, 5 seeds): {ratio:.2f}x")
    _STEP_SPEEDUP["dqn_gru_skip"] = _STEP_SPEEDUP.get("dqn_gru", 1.0)


def test_projection():
    if "train dqn, 1 seed" in RESULTS and "Stable-Baselines3 DQN, 1 seed" in RESULTS:
        ratio = RESULTS["train dqn, 1 seed"] / RESULTS["Stable-Baselines3 DQN, 1 seed"]
        NOTES.append(f"repro dqn / Stable-Baselines3 DQN (1 seed, same settings): {ratio:.2f}x")
    if not all((m, 5) in _PER_STEP_MS for m in PAPER_METHODS):
        pytest.skip("needs the 5-seed throughput figures")
    # Default grid: 3 methods x 5 seeds x 3000 episodes; a trained agent rarely collides, so
    # episodes run to the 250-step limit: bound the work by 3000 x 250 env steps per run.
    steps_per_run = 3000 * 250
    jobs = [Job(make_run_config(m), tuple(range(5))) for m in PAPER_METHODS]
    # with the faster (fused) step where it was measured, scaled by its measured speedup
    measured = {m: _PER_STEP_MS[(m, 5)] / _STEP_SPEEDUP.get(m, 1.0) for m in PAPER_METHODS}
    loads = sorted((measured[j.config.method] for j in jobs), reverse=True)
    workers = [0.0, 0.0]
    for load in loads:
        workers[workers.index(min(workers))] += load
    hours = max(workers) * steps_per_run / 1000 / 3600
    NOTES.append(
        f"projected default grid (<= 750k steps per run, 5-seed groups, 2 cores, "
        f"update {'auto' if _STEP_SPEEDUP else 'autograd'}): <= {hours:.2f} h"
    )
    FINAL.append(f"grid projection: {hours:.2f} h")
    model = _schedule(jobs, 2) * steps_per_run / 1000 / 3600
    NOTES.append(
        f"(grid cost model FIXED_MS={FIXED_MS} PER_SEED_MS={PER_SEED_MS}: "
        f"{model:.2f} h for the same grid)"
    )
    assert math.isfinite(hours)


def _agent_steps(agent, n, rng):
    """n lockstep steps of act + observe + learn on synthetic observations (no env)."""
    for _ in range(n):
        actions, _ = agent.act()
        for k in range(len(agent.seeds)):
            agent.observe(k, int(actions[k]), 1.0, False, rng.random(26, dtype="float32"))
        agent.learn()


@pytest.mark.parametrize("n_seeds", [1, 5])
@pytest.mark.parametrize("network", ["dqn", "dqn_gru"])
def test_agent_update_cost(benchmark, network, n_seeds):
    """Acting + one gradient step per env step, without the env: the learning floor."""
    import numpy as np

    from repro.agents.dqn import DQNAgent

    torch.set_num_threads(1)
    agent = DQNAgent(METHODS[network], list(range(n_seeds)), 26, 5)
    rng = np.random.default_rng(0)
    for k in range(n_seeds):
        agent.begin_episode(k, rng.random(26, dtype="float32"))
    _agent_steps(agent, 100, rng)  # past learning_starts
    block = 100
    benchmark.pedantic(_agent_steps, args=(agent, block, rng), rounds=5, warmup_rounds=1)
    per_step = benchmark.stats.stats.min / block
    RESULTS[f"agent only {network}, {n_seeds} seed(s) (seed-steps)"] = n_seeds / per_step
