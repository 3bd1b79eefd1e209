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
