"""The conditions sweep: every trained run and the heading rule, evaluated (no training) under
a fixed list of task conditions, decided before any result in the ROS-Gazebo profile was seen.

A condition is an evaluation task and, optionally, random start poses. It names its stage and
control loop absolutely: a field it leaves out takes the ideal task's default (stage 1,
profile ``ideal``), not the training task's, so ``ideal`` is the same task for a run trained
on stage 3 of the ROS-Gazebo loop as for one trained in the ideal task (``evaluation_task``).
Only the other ``TaskConfig`` fields (rewards, LiDAR noise, time limit) come from the run.
The cases (goals from the evaluation seed), the policy rule and the numbers are the Table IV
protocol's (``repro.evaluate``). Each (policy, condition) evaluation is cached in

    <data>/conditions/<condition>/<source>/<method>/seed<k>/eval_<checkpoint>.csv  (+ .json)

where ``<source>`` is the data directory the run comes from (``runs`` for the default grid,
``baselines`` for the heading rule) and the ``.json`` is the evaluation's spec with the CSV's
sha256, so a rerun only computes what is missing, not the file computed, or stale (another
condition definition, checkpoint or version of what the evaluation computes:
``repro.numerics.EVALUATION_NUMERICS``).
The reference policies (``repro.schema.REFERENCE_RULES``: the heading rule and the clearance
rule, each with skip 1 and 10) appear as methods of those names with seed 0 and checkpoint
0. Runs of other training regimes (``<data>/ros_gazebo/``, ...) are evaluated too, each
under its own source name.

One more family is not a condition of the list (so not in ``conditions.json``):
``without_skipping`` (``WITHOUT_SKIPPING``), every run whose method skips, at each of its
checkpoints, on its own training task, evaluated greedily at every step (skip 1 instead of
its own); its spec records the ``action_skip`` it used.
``repro.report.conditions`` turns the files into ``conditions.csv``/``.md`` and
``figures/conditions.png``.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

from repro import artifacts, layout, lifecycle, numerics
from repro.config import EVAL_SEED, TaskConfig, derive_task, task_dict
from repro.schema import ENV_PROFILE_OPTIONS, REFERENCE_RULES

ROS_GAZEBO_LATENCIES = (0.0, 0.05, 0.1, 0.2, 0.3, 0.4)


@dataclass(frozen=True)
class Condition:
    name: str
    description: str
    # TaskConfig fields replaced for the evaluation; None: the run's own task, unchanged
    task: dict | None = field(default_factory=dict)
    random_start: bool = False


WITHOUT_SKIPPING = Condition(
    "without_skipping",
    "each skipping run on its own training task at every checkpoint, greedy at every step "
    "(evaluated with skip 1 instead of its own)",
    task=None,
)
SKIPPING_METHODS = ("dqn_gru_skip", "dqn_skip")  # the methods whose skip is not 1


def condition_names() -> list[str]:
    """Every name ``plan``'s ``only`` (``repro conditions --only``) takes."""
    return [c.name for c in conditions()] + [WITHOUT_SKIPPING.name]


def _profile_elements() -> dict[str, dict]:
    """Leave-one-out groups: each profile element and the ideal values that switch it off."""
    from repro.schema import ENV_PROFILES as PROFILES

    ideal = PROFILES["ideal"]
    groups = {"latency": ("compute_latency", "latency_jitter")}
    groups.update({k: (k,) for k in ENV_PROFILE_OPTIONS if k not in groups["latency"]})
    groups["latency_jitter"] = ("latency_jitter",)
    return {name: {k: getattr(ideal, k) for k in keys} for name, keys in groups.items()}


def conditions() -> list[Condition]:
    """The fixed list of issue 11, in order."""
    ros = {"profile": "ros_gazebo"}
    out = [
        Condition("ideal", "today's task: synchronous, exact, stage 1 (the Table IV protocol)"),
        Condition("ros_gazebo", "the paper's ROS-Gazebo loop, stage 1, C = 0.15 +- 0.05 s", ros),
    ]
    for c in ROS_GAZEBO_LATENCIES:
        out.append(
            Condition(
                f"ros_gazebo_C{c:g}",
                f"ROS-Gazebo, compute latency C = {c:g} s, no jitter",
                {**ros, "compute_latency": c, "latency_jitter": 0.0},
            )
        )
    for element, ideal_values in _profile_elements().items():
        out.append(
            Condition(
                f"ros_gazebo_without_{element}",
                f"ROS-Gazebo with {element} as in the ideal task (leave-one-out)",
                {**ros, **ideal_values},
            )
        )
    out.append(
        Condition(
            "ideal_random_start",
            "ideal, random start poses (>= 0.3 m from walls and goal, uniform yaw)",
            random_start=True,
        )
    )
    for profile in ("ideal", "ros_gazebo"):
        for stage in (2, 3):
            out.append(
                Condition(
                    layout.regime_name(profile, stage),
                    f"{profile}, stage {stage} ({'static' if stage == 2 else 'moving'} cylinders)",
                    {"profile": profile, "stage": stage},
                )
            )
    return out


# The regime a condition's task starts from (stage and control loop; ``derive_task`` resets
# the profile's options): never the trained run's.
REGIME_DEFAULTS = {"stage": 1, "profile": "ideal"}


def evaluation_task(condition: Condition, base: TaskConfig) -> TaskConfig:
    """The task ``condition`` evaluates in: the regime fields from the condition alone
    (defaults: stage 1, the ideal task), every other field from ``base`` (the run's task);
    a condition without a task (``WITHOUT_SKIPPING``) evaluates in ``base`` itself."""
    if condition.task is None:
        return base
    return derive_task(base, {**REGIME_DEFAULTS, **condition.task})


@dataclass(frozen=True)
class Item:
    """One (policy, condition) evaluation."""

    condition: Condition
    source: str  # "runs" (the default grid), "ros_gazebo", ..., or "baselines"
    method: str
    seed: int
    checkpoint: int
    run: str | None  # run directory; None for a reference rule
    action_skip: int | None = None  # held at evaluation; None: the policy's own

    def path(self, data: Path) -> Path:
        return layout.conditions_eval_path(
            data, self.condition.name, self.source, self.method, self.seed, self.checkpoint
        )


def _base(item: Item) -> tuple[TaskConfig, int]:
    """The policy's own task and evaluation seed (the heading rule's: the defaults)."""
    if item.run is None:
        return TaskConfig(), EVAL_SEED
    from repro.config import run_config_from_dict

    config = run_config_from_dict(artifacts.read_manifest(Path(item.run))["config"])
    return config.task, config.eval_seed


def _spec(item: Item, eval_episodes: int, task: TaskConfig) -> dict:
    """What an evaluation depends on; ``task`` is ``evaluation_task`` of the item."""
    spec = {
        "condition": dataclasses.asdict(item.condition),
        "task": task_dict(task),
        "source": item.source,
        "method": item.method,
        "seed": item.seed,
        "checkpoint": item.checkpoint,
        "eval_episodes": eval_episodes,
        "evaluation_numerics": numerics.EVALUATION_NUMERICS,
    }
    if item.action_skip is not None:  # only then: the other specs stay what they were
        spec["action_skip"] = item.action_skip
    if item.run is not None:
        ckpt = layout.checkpoint_path(item.run, item.checkpoint)
        spec["checkpoint_sha256"] = artifacts.sha256_file(ckpt)
    return spec


def _with_evaluation_numerics(stored: dict) -> dict:
    """A stored spec with its evaluation version as numerics: specs written before the
    numerics version existed name the evaluation code's source hash instead."""
    if "evaluation_code" in stored and "evaluation_numerics" not in stored:
        stored = dict(stored)
        code = stored.pop("evaluation_code")
        stored["evaluation_numerics"] = numerics.LEGACY_EVALUATION_CODE_NUMERICS.get(code)
    return stored


def csv_problem(csv: Path, stored: dict) -> str | None:
    """Why the cached ``csv`` is not the evaluation its stored spec describes, or None: its
    sha256 differs from the spec's ``csv_sha256``, or (specs written before the checksum)
    it does not hold ``eval_episodes`` numeric rows."""
    recorded = stored.get("csv_sha256")
    if recorded is not None:
        return None if artifacts.sha256_file(csv) == recorded else "checksum differs from its spec"
    from repro.report.data import read_csv_checked
    from repro.schema import EVAL_COLUMNS

    try:
        rows = len(read_csv_checked(csv, EVAL_COLUMNS))
    except artifacts.CorruptFileError as e:
        return str(e).removeprefix(f"{csv}: ")
    wanted = stored.get("eval_episodes")
    return None if rows == wanted else f"{rows} rows, its spec says {wanted!r}"


def _is_current(item: Item, data: Path, eval_episodes: int) -> bool:
    csv, meta = item.path(data), item.path(data).with_suffix(".json")
    if not (csv.exists() and meta.exists()):
        return False
    try:
        stored = _with_evaluation_numerics(json.loads(meta.read_text()))
        if not isinstance(stored, dict) or csv_problem(csv, stored) is not None:
            return False  # not the file its spec describes: computed again
    except (OSError, ValueError, TypeError):
        return False
    stored = {k: v for k, v in stored.items() if k != "csv_sha256"}
    base = _base(item)[0]
    task = evaluation_task(item.condition, base)
    spec = _spec(item, eval_episodes, task)
    if "task" not in stored:
        # Written before the spec recorded its task (before commit 0a97ffe), when a condition
        # replaced only its own fields in the run's training task. Such a file is current
        # only where that gave the same task (ideal-task runs, the heading rule, conditions
        # that name stage and profile); the others are recomputed.
        legacy = dataclasses.replace(base, **(item.condition.task or {}))
        return legacy == task and stored == {k: v for k, v in spec.items() if k != "task"}
    return stored == spec


def run_sources(data: Path) -> dict[str, Path]:
    """The grids the sweep evaluates (``layout.Grid.swept``) that have finished runs, as
    {source name: runs directory}: ``runs`` (the main grid) first, then by name."""
    swept = sorted(
        (g for g in layout.grids(data) if g.swept), key=lambda g: (g.kind != layout.MAIN, g.source)
    )
    found = {g.source: g.runs for g in swept}
    return {k: v for k, v in found.items() if any(v.glob(f"*/seed*/{layout.MANIFEST}"))}


def plan(data: Path, only: list[str] | None = None) -> list[Item]:
    """Every (policy, condition): the reference rules, and each finished run at its last
    checkpoint; then the ``WITHOUT_SKIPPING`` family. ``only`` restricts the conditions
    (and the family) to those names (e.g. the smoke test)."""
    from repro.artifacts import read_manifest

    policies = [(layout.BASELINES, m, 0, 0, None) for m in REFERENCE_RULES]
    skipping = []
    for source, runs_dir in run_sources(data).items():
        for manifest_path in sorted(runs_dir.glob("*/seed*/manifest.json")):
            d = manifest_path.parent
            manifest = read_manifest(d)
            method, seed = manifest["method"], int(manifest["seed"])
            checkpoints = sorted(int(c) for c in manifest["config"]["checkpoints"])
            policies.append((source, method, seed, checkpoints[-1], str(d)))
            if method in SKIPPING_METHODS:
                skipping += [(source, method, seed, c, str(d), 1) for c in checkpoints]
    unknown = sorted(set(only or ()) - set(condition_names()))
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown}; see repro.conditions.conditions()")
    chosen = [c for c in conditions() if only is None or c.name in only]
    items = [Item(c, *p) for c in chosen for p in policies]
    if only is None or WITHOUT_SKIPPING.name in only:
        items += [Item(WITHOUT_SKIPPING, *p) for p in skipping]
    return items


def evaluate_item(item: Item, data: str, eval_episodes: int) -> str:
    """Evaluate one (policy, condition) and write its CSV and spec; returns its path."""
    import torch

    torch.set_num_threads(1)
    from repro import load_policy
    from repro.evaluate import evaluate, make_cases, make_starts, reference_policy

    base, seed = _base(item)
    task = evaluation_task(item.condition, base)
    if item.run is None:
        name, skip = REFERENCE_RULES[item.method]
        policy = reference_policy(name, task, skip)
    else:
        policy = load_policy(item.run, item.checkpoint, action_skip=item.action_skip)
    cases = make_cases(eval_episodes, seed)
    starts = make_starts(task, cases, seed) if item.condition.random_start else None
    results, _paths = evaluate(policy, task, cases, seed, starts=starts)
    path = item.path(Path(data))
    spec = _spec(item, eval_episodes, task)
    spec["csv_sha256"] = artifacts.atomic_write_csv(path, results)  # the file computed
    artifacts.atomic_write_json(path.with_suffix(".json"), spec)
    return str(path)


def run_sweep(
    data: str | Path,
    eval_episodes: int = 100,
    jobs: int = 2,
    progress: bool = True,
    only: list[str] | None = None,
) -> int:
    """Evaluate what is missing or stale; returns the number of evaluations computed."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm import tqdm

    data = Path(data)
    items = plan(data, only)
    # The whole fixed list, whatever ``only`` computes: the report reads its conditions (and
    # their order) from this file, so computing one family must not drop the others.
    artifacts.atomic_write_json(
        layout.conditions_list_path(data), [dataclasses.asdict(c) for c in conditions()]
    )
    todo = [it for it in items if not _is_current(it, data, eval_episodes)]
    if not todo:
        return 0
    bar = tqdm(
        total=len(todo), unit="eval", desc="conditions", file=sys.stderr, disable=not progress
    )
    ctx = mp.get_context("spawn")
    # Workers die with this process (their files are written atomically: a kill loses only
    # the evaluations in flight, which a rerun computes).
    pool = ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=ctx,
        initializer=lifecycle.die_with_parent,
        initargs=(os.getpid(), signal.SIGKILL),
    )
    try:
        futures = [pool.submit(evaluate_item, it, str(data), eval_episodes) for it in todo]
        for f in as_completed(futures):
            f.result()
            bar.update(1)
    except BaseException:
        _stop(pool)
        raise
    finally:
        bar.close()
    pool.shutdown(wait=True)
    return len(todo)


def _stop(pool) -> None:
    """Stop the sweep now (a stop signal, a failed evaluation): the evaluations in flight are
    killed (a rerun computes them; the finished ones stay cached), the queued ones dropped.
    Leaving the pool's block would instead wait for every queued evaluation."""
    with lifecycle.deferred():  # a second signal must not interrupt the cleanup
        for process in list(getattr(pool, "_processes", {}).values()):
            if process.is_alive():
                process.kill()
        pool.shutdown(wait=True, cancel_futures=True)
