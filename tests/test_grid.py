"""The grid: group planning, the local process pool and the submitit code path."""

from pathlib import Path

import pandas as pd
import pytest

from repro.artifacts import verify_run
from repro.config import make_run_config
from repro.grid import Job, _schedule, plan, run_grid
from repro.runs import run_dir
from repro.train import train


def configs(**kw):
    return [make_run_config(m, **kw) for m in ("dqn", "dqn_gru", "dqn_gru_skip")]


def test_plan_covers_every_run_once_and_balances_two_workers():
    jobs = plan(configs(), list(range(5)), 2, Path("/nonexistent"))
    runs = sorted((j.config.method, s) for j in jobs for s in j.seeds)
    assert runs == sorted((m, s) for m in ("dqn", "dqn_gru", "dqn_gru_skip") for s in range(5))
    one_group_each = [Job(c, tuple(range(5))) for c in configs()]
    assert _schedule(jobs, 2) <= _schedule(one_group_each, 2)
    assert jobs == sorted(jobs, key=Job.cost, reverse=True)


def test_plan_respects_a_fixed_group_size_and_skips_finished_runs(tmp_path):
    cfg = make_run_config("dqn", episodes=2, checkpoints=(2,), eval_episodes=1)
    train(cfg, [1], tmp_path, progress=False)
    jobs = plan([cfg], [0, 1, 2, 3], 2, tmp_path, group_size=2)
    assert sorted(s for j in jobs for s in j.seeds) == [0, 2, 3]
    assert all(len(j.seeds) <= 2 for j in jobs)
    assert plan([cfg], [1], 2, tmp_path) == []


@pytest.mark.parametrize("executor", ["local", "submitit-local"])
def test_grid_executors_train_every_run(tmp_path, executor):
    cfgs = [
        make_run_config(m, episodes=3, checkpoints=(3,), eval_episodes=2)
        for m in ("dqn", "dqn_gru_skip")
    ]
    failures = run_grid(cfgs, [0, 1], tmp_path, jobs=2, executor=executor, progress=False)
    assert failures == []
    for c in cfgs:
        for s in (0, 1):
            manifest = verify_run(run_dir(tmp_path, c.method, s))
            assert manifest["episodes"] == 3


def test_grid_results_equal_single_runs(tmp_path):
    cfg = make_run_config("dqn_gru", episodes=3, checkpoints=(3,), eval_episodes=2)
    run_grid([cfg], [0, 1], tmp_path / "grid", jobs=2, progress=False, group_size=1)
    (alone,) = train(cfg, [1], tmp_path / "alone", progress=False)
    a = pd.read_csv(alone / "episodes.csv")
    b = pd.read_csv(run_dir(tmp_path / "grid", "dqn_gru", 1) / "episodes.csv")
    pd.testing.assert_frame_equal(a, b)


def test_unknown_executor():
    with pytest.raises(ValueError, match="executor"):
        run_grid(configs(episodes=2, checkpoints=(2,)), [0], "/tmp/unused-grid", executor="k8s")


def test_a_worker_trains_groups_past_dynamos_recompile_limit(tmp_path, monkeypatch, request):
    # The fused step compiles with static shapes (fullgraph=True, dynamic=False), once per
    # batch size, and a group's batch shrinks as its seeds finish. Two MLP groups of 5 in one
    # worker (10 compilations), or one group of 12, passed dynamo's limit of 8 and failed at
    # the end of training (issue 17's ideal grid, dqn_stack and dqn_skip).
    import queue

    import torch
    import torch._dynamo

    from repro import grid

    config = torch._dynamo.config
    # Restored by setattr: monkeypatch's undo leaves this config entry hidden (torch's config
    # module hides an entry it was asked to delete), which breaks any later compile.
    saved = config.recompile_limit
    request.addfinalizer(lambda: setattr(config, "recompile_limit", saved))
    torch._dynamo.reset()
    step = torch.compile(lambda x: x + 1, backend="eager", fullgraph=True, dynamic=False)

    def train_like_lockstep(config, seeds, out, **kwargs):
        width = config.agent.history * 26  # the MLP's input: the stacked window
        for batch in range(len(seeds), 0, -1):
            step(torch.zeros(batch, width))

    monkeypatch.setattr(grid, "train", train_like_lockstep)
    # Without a fresh compiler state per group, the second group fails:
    first, stack = make_run_config("dqn"), make_run_config("dqn_stack")
    train_like_lockstep(first, range(5), tmp_path)
    with pytest.raises(torch._dynamo.exc.FailOnRecompileLimitHit):
        train_like_lockstep(stack, range(5), tmp_path)
    # The worker resets it: any number of groups, and groups larger than the default limit.
    for job in (
        Job(first, tuple(range(5))),
        Job(stack, tuple(range(5))),
        Job(first, tuple(range(12))),
    ):
        grid._worker(job, str(tmp_path), "cpu", "autograd", queue.Queue())
