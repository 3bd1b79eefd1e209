"""Training throughput: each method with 1 seed and 5 seeds in lockstep, against
Stable-Baselines3 DQN with the same settings on the same task; the whole training step on
the fastest update path against the autograd reference; what 10 seeds in lockstep cost
against 5; and the projected wall time of the stage-2 confirmatory grid.

Run: make bench   (or .venv/bin/python -m pytest benchmarks --benchmark-enable -s)

A figure is env steps per second including one gradient step per env step (Algorithm 1),
action selection, replay sampling and logging: the real ``repro.train.train`` on a short
run (6 episodes, evaluated at the last; each seed's first ``learning_starts`` steps take no
update). Lockstep figures are given per seed (seed-steps/s) and in total. Rates are per
second of this process's CPU time (``time.process_time``; torch runs one thread, the env
in-process), measured side by side in interleaved rounds, so that a loaded machine hits the
compared figures alike; on this machine's shared cores CPU time still varies from round to
round, so the training step's note gives each round's ratio.
``REPRO_BENCH_EPISODES`` shortens the runs (a smoke run of the benchmark code).

Before a timed round, the compiled update is built (or loaded from the cache) for every
group size the round can reach (seeds leave a group as they finish, and each new size is a
compilation; a 1-episode warm-up run does not reach every size that learns).

The lockstep figures (10 seeds against 5, and the grid projection) are not short real runs:
there, groups shrink as their seeds finish and each seed's first ``learning_starts`` steps
take no update, so a figure would mix group sizes and steps without an update in
proportions that depend on the seeds' episode lengths. They time the loop's body
(``_lockstep_group``) for a fixed group once every seed learns.
"""

import itertools
import math
import os
import tempfile
import time

import numpy as np
import pandas as pd
import pytest
import torch

from benchmarks.bench_update import _variant
from benchmarks.conftest import FINAL, NOTES, RESULTS
from repro import env as nav
from repro.agents.dqn import DQNAgent
from repro.config import METHODS, make_run_config
from repro.grid import FIXED_MS, PER_SEED_MS, Job
from repro.schema import ABLATION_METHODS, CONTROL_TIMESTEP, PAPER_METHODS
from repro.train import train, training_env

EPISODES = int(os.environ.get("REPRO_BENCH_EPISODES", "6"))
ROUNDS = 3  # interleaved rounds of each side-by-side comparison; a figure is their median
# The training step's rounds: on this shared machine one round's ratio ranged 1.22-1.82x
STEP_ROUNDS = 5
FAST_PATHS = ("auto", "flat")  # auto: the fused step where it compiles (the grids' path)
_PER_STEP_MS: dict[tuple[str, int], float] = {}
# The stage-2 confirmatory grid: the loop's stage 2, the paper's methods with 10 seeds and the
# ablations with 5, 3000 episodes each.
STAGE2_TASK = {"profile": "ros_gazebo", "stage": 2}
STAGE2_SEEDS = {**{m: 10 for m in PAPER_METHODS}, **{m: 5 for m in ABLATION_METHODS}}
# The group sizes of the grid's choices (stage2_grid_hours: each method whole or in halves)
LOCKSTEP_SIZES = tuple(
    sorted({k for n in STAGE2_SEEDS.values() for k in (n, n - n // 2, n // 2) if k > 0})
)
LOCKSTEP_STEPS = 150  # lockstep steps per timed round
STAGE2_EPISODES = 3000


@pytest.fixture(autouse=True, scope="module")
def _room_to_recompile():
    """The compiled steps are static-shape: one compilation per number of seeds, and groups
    of 1-10 seeds shrink as their seeds finish; dynamo's default limit (8) would fail with
    fullgraph=True (repro.grid.fresh_compiler_state), a reset per run would time reloads."""
    import torch._dynamo

    config = torch._dynamo.config
    old = config.recompile_limit
    config.recompile_limit = max(old, 64)
    yield
    config.recompile_limit = old


def _warm_updates(method: str, update: str, seeds: int) -> None:
    """Compile (or load from the cache) the update of every group size 1..seeds."""
    torch.set_num_threads(1)
    for n in range(1, seeds + 1):
        _variant(method, update, n)()


def _train_rate(
    method: str, seeds: list[int], update: str = "autograd", episodes=EPISODES, task=None
):
    """Seed-steps per CPU second of a short real training run."""
    torch.set_num_threads(1)
    overrides = {"task": dict(task)} if task else {}
    cfg = make_run_config(
        method,
        episodes=episodes,
        checkpoints=(episodes,),
        eval_episodes=1,
        snapshot_every=1000,
        **overrides,
    )
    with tempfile.TemporaryDirectory() as out:
        start = time.process_time()
        dirs = train(cfg, seeds, out, progress=False, update=update)
        elapsed = time.process_time() - start
        steps = sum(int(pd.read_csv(d / "episodes.csv")["env_steps"].iloc[-1]) for d in dirs)
    return steps / elapsed


def _side_by_side(runs: dict, rounds: int = ROUNDS) -> tuple[dict, dict]:
    """Each named zero-argument rate in ``rounds`` interleaved rounds: (the medians, every
    round's figures)."""
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            rates[name].append(run())
    for name, values in rates.items():
        print(f"  {name:<24} " + " ".join(f"{v:8.1f}" for v in values) + "  seed-steps/CPU s")
    return {name: float(np.median(values)) for name, values in rates.items()}, rates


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


_FASTEST: dict[str, str] = {}  # network -> the update path of the fastest training step


@pytest.mark.parametrize("method", ["dqn_gru", "dqn"])
def test_training_step_speedup(benchmark, method):
    """The whole training step on each fast update path against the autograd reference,
    5 seeds in lockstep, interleaved in one process (after a compile warm-up)."""
    seeds = list(range(5))
    for path in FAST_PATHS:
        _warm_updates(method, path, len(seeds))

    def rounds():
        runs = {p: (lambda p=p: _train_rate(method, seeds, p)) for p in ("autograd", *FAST_PATHS)}
        return _side_by_side(runs, STEP_ROUNDS)

    rates, every = benchmark.pedantic(rounds, rounds=1, iterations=1)
    fastest = max(FAST_PATHS, key=rates.__getitem__)
    _FASTEST[METHODS[method].network] = fastest
    ratio = rates[fastest] / rates["autograd"]
    for path in FAST_PATHS:
        paired = np.divide(every[path], every["autograd"])  # each round's own ratio
        NOTES.append(
            f"training step ({method}, 5 seeds), update {path}: "
            f"{rates[path] / rates['autograd']:.2f}x vs autograd (each round's: "
            + ", ".join(f"{r:.2f}" for r in paired)
            + ")"
        )
    line = f"training step speedup vs reference ({method}, 5 seeds): {ratio:.2f}x"
    (FINAL if method == "dqn_gru" else NOTES).append(line)
    NOTES.append(f"  fastest training step ({method}): update {fastest}")


def _fastest(method: str) -> str:
    return _FASTEST.get(METHODS[method].network, "auto")


def _lockstep_group(method: str, n_seeds: int, update: str):
    """A lockstep group of ``n_seeds`` seeds of ``method`` on the stage-2 loop, every seed
    past ``learning_starts``; returns ``step()``, one pass of repro.train's loop body: act,
    each env's step, observe (an ended episode restarts), one gradient step for every seed.
    No logs, checkpoints or evaluations: what a lockstep step costs once every seed learns,
    which short real runs cannot show (their groups shrink as seeds finish, and the first
    ``learning_starts`` steps of each seed take no update)."""
    torch.set_num_threads(1)
    cfg = make_run_config(method, task=STAGE2_TASK)
    seeds = list(range(n_seeds))
    agent = DQNAgent(cfg.agent, seeds, nav.OBS_DIM, nav.NUM_ACTIONS, "cpu", update)
    envs = [training_env(cfg, s) for s in seeds]
    for k, env in enumerate(envs):
        agent.begin_episode(k, nav.flatten_observation(env.reset().observation))

    def step():
        actions, _ = agent.act()
        for k, env in enumerate(envs):
            ts = env.step(int(actions[k]))
            terminal = ts.last() and ts.discount == 0.0
            obs = nav.flatten_observation(ts.observation)
            agent.observe(k, int(actions[k]), ts.reward, terminal, obs)
            if ts.last():
                agent.end_episode(k)
                agent.begin_episode(k, nav.flatten_observation(env.reset().observation))
        agent.learn()

    for _ in range(cfg.agent.learning_starts + 20):
        step()
    return step


def _lockstep_ms(method: str, sizes=LOCKSTEP_SIZES) -> dict[int, float]:
    """CPU milliseconds per lockstep step of ``method`` on the stage-2 loop with each
    number of seeds once every seed learns (``_lockstep_group``), on its fastest path: the
    median of interleaved rounds of LOCKSTEP_STEPS steps, every group kept across rounds."""
    path = _fastest(method)
    groups = {n: _lockstep_group(method, n, path) for n in sizes}

    def timed(n):
        start = time.process_time()
        for _ in range(LOCKSTEP_STEPS):
            groups[n]()
        return LOCKSTEP_STEPS * n / (time.process_time() - start)

    print(f"\n{method}, stage-2 loop, every seed learning, update {path}:")
    rates, _ = _side_by_side({f"{method} {n} seeds": (lambda n=n: timed(n)) for n in sizes})
    out = {n: 1000.0 * n / rates[f"{method} {n} seeds"] for n in sizes}
    for n, ms in out.items():
        _PER_STEP_MS[(method, n, "stage2")] = ms
    return out


def test_lockstep_cost_10_vs_5_seeds(benchmark):
    ms = benchmark.pedantic(_lockstep_ms, args=("dqn_gru",), rounds=1, iterations=1)
    FINAL.append(f"lockstep cost 10 vs 5 seeds (dqn_gru): {ms[10] / ms[5]:.2f}x")
    NOTES.append(
        f"  dqn_gru lockstep step, stage-2 loop, every seed learning, update "
        f"{_fastest('dqn_gru')}: {ms[5]:.2f} ms (5 seeds), {ms[10]:.2f} ms (10 seeds), CPU time"
    )


def test_mlp_lockstep_cost(benchmark):
    """The MLP's lockstep step on the stage-2 loop (the projection's other network)."""
    ms = benchmark.pedantic(_lockstep_ms, args=("dqn",), rounds=1, iterations=1)
    NOTES.append(
        f"  dqn lockstep step, stage-2 loop, every seed learning, update "
        f"{_fastest('dqn')}: {ms[5]:.2f} ms (5 seeds), {ms[10]:.2f} ms (10 seeds), CPU time"
    )


def stage2_grid_hours(per_step_ms, workers: int = 2, steps_per_run: int | None = None):
    """Projected hours of the stage-2 confirmatory grid on ``workers`` cores.

    ``per_step_ms(network, seeds)``: ms per lockstep step of a group. Each method's seeds
    train as one lockstep group or as two halves (whichever the makespan prefers), groups
    go to the workers longest first, and every run is bounded by 3000 episodes at the time
    limit (a trained agent rarely collides)."""
    if steps_per_run is None:
        task = make_run_config("dqn", task=STAGE2_TASK).task
        steps_per_run = STAGE2_EPISODES * round(task.time_limit / CONTROL_TIMESTEP)
    options = []
    for method, seeds in STAGE2_SEEDS.items():
        net = METHODS[method].network
        whole = [per_step_ms(net, seeds)]
        halves = [per_step_ms(net, seeds - seeds // 2), per_step_ms(net, seeds // 2)]
        options.append([whole, halves] if seeds >= 2 else [whole])
    best = math.inf
    for choice in itertools.product(*options):
        loads = [0.0] * workers
        for load in sorted((c for group in choice for c in group), reverse=True):
            loads[loads.index(min(loads))] += load
        best = min(best, max(loads))
    return best * steps_per_run / 1000 / 3600


def test_projection():
    if "train dqn, 1 seed" in RESULTS and "Stable-Baselines3 DQN, 1 seed" in RESULTS:
        ratio = RESULTS["train dqn, 1 seed"] / RESULTS["Stable-Baselines3 DQN, 1 seed"]
        NOTES.append(f"repro dqn / Stable-Baselines3 DQN (1 seed, same settings): {ratio:.2f}x")
    nets = {"gru": "dqn_gru", "mlp": "dqn"}
    if not all((m, n, "stage2") in _PER_STEP_MS for m in nets.values() for n in LOCKSTEP_SIZES):
        pytest.skip("needs the stage-2 lockstep figures")

    def per_step_ms(net, seeds):  # measured at every group size the grid's choices use
        return _PER_STEP_MS[(nets[net], seeds, "stage2")]

    hours = stage2_grid_hours(per_step_ms)
    FINAL.append(f"grid projection: {hours:.2f} h")
    NOTES.append(
        "projected stage-2 confirmatory grid (3 paper methods x 10 seeds + 3 ablations x 5, "
        f"3000 episodes at the time limit, 2 cores, fastest paths {dict(_FASTEST) or 'auto'}): "
        f"{hours:.2f} h; measured ms per lockstep step (CPU time, every seed learning): "
        + "; ".join(
            f"{net} " + ", ".join(f"{per_step_ms(net, n):.2f} ({n})" for n in LOCKSTEP_SIZES)
            for net in nets
        )
    )

    for net in nets:  # the line repro.grid's cost model takes (FIXED_MS + PER_SEED_MS * S)
        measured = [per_step_ms(net, n) for n in LOCKSTEP_SIZES]
        per_seed, fixed = np.polyfit(LOCKSTEP_SIZES, measured, 1)
        NOTES.append(f"  {net} least-squares line: {fixed:.2f} + {per_seed:.2f} S ms")

    def grid_model(net, seeds):
        return Job(make_run_config(nets[net]), tuple(range(seeds))).cost()

    NOTES.append(
        f"(grid cost model FIXED_MS={FIXED_MS} PER_SEED_MS={PER_SEED_MS}: "
        f"{stage2_grid_hours(grid_model):.2f} h for the same grid)"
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
