"""The (method, seed) grid: which runs, grouped how, executed where.

Seeds of one method train in lockstep groups (one process each, torch with 1 thread). The
group size trades batching gains against load balance: ``plan`` picks it with a small cost
model (milliseconds per env step, measured by ``make bench`` on the 2-core reference
machine) and assigns groups to workers longest-first. Executors: ``local`` (a process
pool), ``slurm`` (one job per group through submitit) and ``submitit-local`` (submitit's
local executor, used by the tests to exercise the SLURM code path without a cluster).
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from repro import artifacts, layout, lifecycle
from repro.config import SLURM_DEFAULTS, ConfigError, RunConfig
from repro.runs import RunLock, check_run, is_finished, run_dir
from repro.train import train

# Milliseconds (CPU) per env step of a lockstep group of S seeds, env included:
# FIXED[network] + PER_SEED[network] * S, the least-squares lines of `make bench` (groups of
# 2, 3, 5 and 10 seeds, every seed learning, the loop's stage 2, the fused or flat update;
# the mean of three runs on 2 AMD EPYC cores, docs/speed.md).
FIXED_MS = {"mlp": 0.7, "gru": 2.1}
PER_SEED_MS = {"mlp": 0.9, "gru": 1.9}


@dataclass(frozen=True)
class Job:
    config: RunConfig
    seeds: tuple[int, ...]

    @property
    def name(self) -> str:
        return f"{self.config.method}[{','.join(map(str, self.seeds))}]"

    def cost(self) -> float:
        net = self.config.agent.network
        return FIXED_MS[net] + PER_SEED_MS[net] * len(self.seeds)


def _chunks(seeds: list[int], size: int) -> list[tuple[int, ...]]:
    n = math.ceil(len(seeds) / size)
    return [tuple(seeds[i::n]) for i in range(n)]


def _schedule(jobs: list[Job], workers: int) -> float:
    loads = [0.0] * workers
    for job in sorted(jobs, key=Job.cost, reverse=True):
        loads[loads.index(min(loads))] += job.cost()
    return max(loads)


def plan(
    configs: list[RunConfig],
    seeds: list[int],
    workers: int,
    out: Path,
    group_size: int | None = None,
) -> list[Job]:
    """Lockstep groups of the unfinished runs, largest first (the order to submit).

    Each method's seeds are split into groups of one size per method; the sizes minimise
    the cost model's makespan on ``workers`` (ties go to larger groups: fewer processes).
    """
    pending = [
        (c, [s for s in seeds if not is_finished(run_dir(out, c.method, s))]) for c in configs
    ]
    pending = [(c, todo) for c, todo in pending if todo]
    if not pending:
        return []
    options = [[group_size] if group_size else list(range(len(todo), 0, -1)) for _, todo in pending]
    best = None
    for sizes in itertools.product(*options):
        jobs = [
            Job(c, chunk)
            for (c, todo), size in zip(pending, sizes, strict=True)
            for chunk in _chunks(todo, size)
        ]
        makespan = _schedule(jobs, workers)
        if best is None or makespan < best[0] - 1e-9:
            best = (makespan, jobs)
    return sorted(best[1], key=Job.cost, reverse=True)


def check_grid(
    configs: list[RunConfig], seeds: list[int], out: Path, force_restart: bool = False
) -> int:
    """Before anything is written: duplicate methods or seeds, runs in use by another
    process, and runs on disk of another config or numerics version are refused
    (``runs.RunConflict``, naming them); with ``force_restart`` the latter are moved aside.
    Returns how many of the runs are finished already."""
    methods = [c.method for c in configs]
    for what, values in (("methods", methods), ("seeds", list(seeds))):
        if len(set(values)) != len(values):
            raise ConfigError(f"{what} must be distinct, got {','.join(map(str, values))}")
    finished = 0
    for config in configs:
        for seed in seeds:
            d = run_dir(out, config.method, seed)
            if d.exists():
                with RunLock(d):
                    finished += check_run(d, config, force_restart) == "finished"
    return finished


def write_spec(data: Path, configs: list[RunConfig], seeds: list[int]) -> None:
    """``<data>/grid.json``: the runs the report expects to find under ``<data>/runs``.

    A grid trained in parts (the paper's methods with 10 seeds, the ablations with 5) is one
    spec: a spec already there with the same episodes, checkpoints and evaluation cases
    keeps its methods and seeds, and gains these (``method_seeds``: each method's own), so a
    call for a subset never rewrites it with less."""
    path = Path(data) / layout.GRID_SPEC
    spec = {
        "episodes": configs[0].episodes,
        "checkpoints": list(configs[0].checkpoints),
        "eval_episodes": configs[0].eval_episodes,
    }
    method_seeds = {c.method: sorted(seeds) for c in configs}
    old = _read_spec(path)
    if old is not None and all(old.get(k) == v for k, v in spec.items()):
        before = old.get("method_seeds") or {m: old.get("seeds", []) for m in old["methods"]}
        order = [*old["methods"], *(m for m in method_seeds if m not in old["methods"])]
        method_seeds = {
            m: sorted(set(before.get(m, [])) | set(method_seeds.get(m, []))) for m in order
        }
    spec = {
        "methods": list(method_seeds),
        "seeds": sorted(set().union(*method_seeds.values())),
        **spec,
    }
    if len({tuple(v) for v in method_seeds.values()}) > 1:
        spec["method_seeds"] = method_seeds
    if old != spec:
        artifacts.atomic_write_json(path, spec)


def _read_spec(path: Path) -> dict | None:
    """An existing grid.json, or None when there is none or it is not a spec."""
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError):
        return None
    ok = isinstance(old, dict) and isinstance(old.get("methods"), list)
    return old if ok and isinstance(old.get("seeds", []), list) else None


def _init_worker(parent: int) -> None:
    """A local worker: dies with the grid process (SIGTERM, a clean stop at the next step),
    leaves SIGINT and SIGHUP to it (the parent stops the workers), handles SIGTERM."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    lifecycle.die_with_parent(parent)
    lifecycle.install(exit_outside_deferred=True)


def _init_manager(parent: int) -> None:
    lifecycle.die_with_parent(parent, signal.SIGKILL)


def fresh_compiler_state(group_size: int) -> None:
    """Reset dynamo before a group trains, with room for one compilation per batch size.

    The fused step is compiled with static shapes (``dynamic=False``), once per number of
    seeds in the batch, and a group's batch shrinks as its seeds finish. Dynamo counts
    recompilations per process (8 by default) and ``fullgraph=True`` turns the 9th into a
    hard failure, so a worker that trains a second MLP group, or one group of more than 8
    seeds, failed near the end of training. Resetting only recompiles the same kernels (the
    numerics, hence the results, are unchanged)."""
    import torch._dynamo

    torch._dynamo.reset()
    config = torch._dynamo.config
    config.recompile_limit = max(config.recompile_limit, group_size + 8)


def _worker(job: Job, out: str, device: str, update: str, messages) -> None:
    import torch

    torch.set_num_threads(1)
    fresh_compiler_state(len(job.seeds))

    def report(method, seed, episode):
        messages.put(("episode", method, seed, episode))

    train(
        job.config,
        list(job.seeds),
        out,
        device=device,
        update=update,
        progress=False,
        on_episode=report,
    )


def _run_job(
    job: Job, out: str, device: str, update: str, messages, parent: int | None = None
) -> tuple[str, str | None]:
    try:
        _worker(job, out, device, update, messages)
        return job.name, None
    except lifecycle.Interrupted as e:
        if parent is not None and not lifecycle.parent_alive(parent):
            os._exit(e.exit_code)  # an orphan: nobody to report to
        return job.name, f"Interrupted: stopped by {e}"
    except Exception as e:  # one failed group must not stop the grid
        return job.name, f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"


def run_grid(
    configs: list[RunConfig],
    seeds: list[int],
    out: str | Path,
    jobs: int = 2,
    executor: str = "local",
    device: str = "cpu",
    group_size: int | None = None,
    slurm: dict | None = None,
    progress: bool = True,
    update: str = "autograd",
) -> list[str]:
    """Train every (method, seed) with the gradient step ``update`` (``train``'s); return
    the failures (empty when all finished)."""
    out = Path(out)
    work = plan(configs, seeds, jobs, out, group_size)
    total_eps = sum(j.config.episodes * len(j.seeds) for j in work)
    if not work:
        return []
    if executor == "local":
        return _run_local(work, out, jobs, device, update, total_eps, progress)
    if executor in ("slurm", "submitit-local"):
        return _run_submitit(work, out, device, update, executor, slurm or {})
    raise ValueError(f"unknown executor {executor!r}; choose local, slurm or submitit-local")


def _run_local(work, out, jobs, device, update, total_eps, progress) -> list[str]:
    from multiprocessing.managers import SyncManager

    from tqdm import tqdm

    ctx = mp.get_context("spawn")  # no forked torch/MuJoCo state in the workers
    manager = SyncManager(ctx=ctx)
    manager.start(_init_manager, (os.getpid(),))
    messages = manager.Queue()
    failures = []
    bar = tqdm(
        total=total_eps,
        unit="ep",
        desc="grid",
        dynamic_ncols=True,
        file=sys.stderr,
        disable=not progress,
    )
    runs_total = sum(len(j.seeds) for j in work)
    runs_done = 0
    length = {j.config.method: j.config.episodes for j in work}  # each run's own length
    queued, active = list(work), {}  # active: future -> (its group, the group's own pool)
    try:
        while queued or active:
            while queued and len(active) < jobs:
                job, pool = queued.pop(0), _group_pool(ctx)
                future = pool.submit(_run_job, job, str(out), device, update, messages, os.getpid())
                active[future] = (job, pool)
            try:
                while True:
                    kind, method, seed, episode = messages.get(timeout=0.5)
                    bar.update(1)
                    if episode == length[method]:
                        runs_done += 1
                    bar.set_postfix_str(f"runs done {runs_done}/{runs_total}", refresh=False)
            except queue.Empty:
                pass
            for f in [f for f in active if f.done()]:
                job, pool = active.pop(f)
                pool.shutdown(wait=True)
                name, error = _outcome(f, job)
                if error:
                    failures.append(f"{name}: {error}")
                    print(f"run group {name} failed: {error.splitlines()[0]}", file=sys.stderr)
    except lifecycle.Interrupted:
        with lifecycle.deferred():  # stop the workers at their next step, then go
            for _job, pool in active.values():
                for process in list((getattr(pool, "_processes", None) or {}).values()):
                    if process.is_alive():
                        process.terminate()
                pool.shutdown(wait=True, cancel_futures=True)
            bar.close()
            manager.shutdown()
        raise
    bar.close()
    manager.shutdown()
    return failures


def _group_pool(ctx):
    """A pool of one worker for one group: a worker that dies (``kill -9``, out of memory)
    breaks only its own group's pool, and the other groups train on."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        max_workers=1, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),)
    )


def _outcome(future, job: Job) -> tuple[str, str | None]:
    """(group, error or None) of a finished group; a worker that died is its group's error."""
    from concurrent.futures.process import BrokenProcessPool

    try:
        return future.result()
    except BrokenProcessPool:
        return job.name, "its worker process died (killed or out of memory); rerun to resume"


def _run_submitit(work, out, device, update, executor, slurm) -> list[str]:
    try:
        import submitit
    except ImportError:
        raise ConfigError(
            f"--executor {executor} needs submitit: pip install submitit "
            "(or the package's [slurm] extra)"
        ) from None

    folder = Path(out) / "submitit" / "%j"
    if executor == "slurm":
        ex = submitit.AutoExecutor(folder=folder, cluster="slurm")
        params = {
            "timeout_min": slurm.get("time", SLURM_DEFAULTS["time"]),
            "cpus_per_task": slurm.get("cpus", SLURM_DEFAULTS["cpus"]),
        }
        if slurm.get("partition"):
            params["slurm_partition"] = slurm["partition"]
        ex.update_parameters(**params)
    else:
        ex = submitit.LocalExecutor(folder=folder)
        ex.update_parameters(timeout_min=slurm.get("time", SLURM_DEFAULTS["time"]))
    handles = [(j, ex.submit(_submitit_entry, j, str(out), device, update)) for j in work]
    failures = []
    for job, handle in handles:
        try:
            handle.result()
        except Exception as e:
            failures.append(f"{job.name}: {type(e).__name__}: {str(e).splitlines()[-1:]}")
    return failures


def _submitit_entry(job: Job, out: str, device: str, update: str) -> str:
    import torch

    torch.set_num_threads(1)
    fresh_compiler_state(len(job.seeds))
    start = time.perf_counter()
    train(job.config, list(job.seeds), out, device=device, update=update, progress=False)
    return f"{job.name} finished in {time.perf_counter() - start:.0f} s"
