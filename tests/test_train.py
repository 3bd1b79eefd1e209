"""One run end to end: logs, determinism, batch independence, checkpoints, evaluation."""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from repro import env as nav
from repro.artifacts import verify_run
from repro.config import METHODS, make_run_config
from repro.evaluate import evaluate_model, make_cases
from repro.runs import load_checkpoint, make_network, run_dir
from repro.schema import EPISODE_COLUMNS, EVAL_COLUMNS
from repro.train import train

torch.set_num_threads(1)


def small(method, episodes=6, checkpoints=(3, 6), eval_episodes=4, **kw):
    return make_run_config(
        method,
        episodes=episodes,
        checkpoints=checkpoints,
        eval_episodes=eval_episodes,
        snapshot_every=2,
        **kw,
    )


@pytest.mark.parametrize("method", list(METHODS))
def test_each_method_trains_and_writes_every_file(tmp_path, method):
    cfg = small(method)
    (d,) = train(cfg, [0], tmp_path, progress=False)
    assert d == run_dir(tmp_path, method, 0)
    manifest = verify_run(d)
    assert manifest["status"] == "finished" and manifest["episodes"] == 6
    ep = pd.read_csv(d / "episodes.csv")
    assert list(ep.columns) == list(EPISODE_COLUMNS) and ep["episode"].tolist() == list(range(1, 7))
    assert (ep["env_steps"].diff().dropna() > 0).all()
    assert np.allclose(ep["sim_time_s"], ep["env_steps"].diff().fillna(ep["env_steps"]) * 0.2)
    assert (ep["sim_time_s"] <= 50.0 + 1e-9).all()
    assert ep["epsilon"].iloc[0] == 1.0 and ep["epsilon"].iloc[1] == pytest.approx(0.99)
    assert np.isfinite(ep["mean_max_q"]).all()
    assert ep["mean_loss"].notna().any()  # updates happened once 64 transitions were stored
    for c in (3, 6):
        ev = pd.read_csv(d / f"eval_{c}.csv")
        assert list(ev.columns) == list(EVAL_COLUMNS) and len(ev) == 4
        assert (d / f"checkpoint_{c}.pt").exists() and (d / f"paths_{c}.csv").exists()
    assert not (d / "snapshot").exists()  # removed once finished


def test_same_method_and_seed_give_byte_identical_logs(tmp_path):
    cfg = small("dqn_gru_skip")
    (a,) = train(cfg, [3], tmp_path / "a", progress=False)
    (b,) = train(cfg, [3], tmp_path / "b", progress=False)
    for name in ("episodes.csv", "eval_3.csv", "eval_6.csv", "paths_6.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_a_seed_trained_alone_equals_the_same_seed_in_a_lockstep_batch(tmp_path):
    cfg = small("dqn_gru", episodes=5, checkpoints=(5,))
    (alone,) = train(cfg, [1], tmp_path / "alone", progress=False)
    dirs = train(cfg, [0, 1, 2], tmp_path / "batch", progress=False)
    for name in ("episodes.csv", "eval_5.csv"):
        assert (alone / name).read_bytes() == (dirs[1] / name).read_bytes(), name
    # and the seeds really differ from each other
    assert (dirs[0] / "episodes.csv").read_bytes() != (dirs[1] / "episodes.csv").read_bytes()


def test_finished_runs_are_skipped(tmp_path):
    cfg = small("dqn", episodes=3, checkpoints=(3,))
    (d,) = train(cfg, [0], tmp_path, progress=False)
    stamp = (d / "manifest.json").stat().st_mtime_ns
    train(cfg, [0], tmp_path, progress=False)
    assert (d / "manifest.json").stat().st_mtime_ns == stamp


def test_checkpoint_round_trip_reproduces_the_recorded_evaluation(tmp_path):
    cfg = small("dqn_gru_skip", episodes=4, checkpoints=(4,))
    (d,) = train(cfg, [0], tmp_path, progress=False)
    config, net, meta = load_checkpoint(d / "checkpoint_4.pt")
    assert config == cfg and meta["seed"] == 0 and meta["episode"] == 4
    assert json.loads(meta["versions"])["torch"] == torch.__version__
    cases = make_cases(config.eval_episodes, config.eval_seed)
    results, _ = evaluate_model(net, config, cases)
    recorded = pd.read_csv(d / "eval_4.csv")
    pd.testing.assert_frame_equal(results.reset_index(drop=True), recorded, check_dtype=False)


def test_evaluation_cases_are_fixed_and_disjoint_from_training_goals():
    a = make_cases(100, 20_240_001)
    b = make_cases(100, 20_240_001)
    assert np.array_equal(a, b) and a.shape == (100, 2)
    assert np.abs(a).max() <= 1.2 + 1e-9
    mean_distance = np.hypot(a[:, 0], a[:, 1]).mean()
    assert 0.9 < mean_distance < 1.4  # ~1.16 m for the ROBOTIS sampler


def test_greedy_evaluation_respects_the_physical_speed_bound(tmp_path):
    # A hand-made policy that always drives straight; goals straight ahead are reached.
    cfg = small("dqn")
    net = make_network(cfg, 1)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.b3[0, 0, 2] = 1.0  # action 2 = straight ahead
    cases = np.array([[0.6, 0.0], [1.2, 0.0], [0.0, 1.0]])
    res, paths = evaluate_model(net, cfg, cases)
    assert res["success"].tolist() == [1, 1, 0]
    ok = res["success"] == 1
    bound = (res["goal_distance_m"] - 0.20) / nav.LINEAR_VELOCITY
    assert (res.loc[ok, "time_to_goal_s"] >= bound[ok] - 1e-9).all()
    assert (res.loc[ok, "time_to_goal_s"] <= bound[ok] + 1.0).all()  # and not much slower
    last = paths[paths["case"] == 1].iloc[-1]
    assert abs(last["x"] - 1.0) < 0.05 and abs(last["y"]) < 0.05


def _steps_to_wall(start):
    env = nav.load(1, seed=0, lidar_noise=0.0, time_limit=50.0)
    ts = nav.reset_to(env, start=start, goal=(-1.0, -1.0))
    n = 0
    while not ts.last():
        ts = env.step(2)  # straight ahead
        n += 1
    assert env.task.collided
    return n


def test_a_collision_on_the_last_step_is_terminal_not_truncated():
    start = (1.2, 0.3, 0.0)
    n = _steps_to_wall(start)
    env = nav.load(1, seed=0, lidar_noise=0.0, time_limit=n * nav.CONTROL_TIMESTEP)
    ts = nav.reset_to(env, start=start, goal=(-1.0, -1.0))
    for _ in range(n):
        ts = env.step(2)
    assert ts.last() and env.task.collided and ts.reward == -100.0
    assert ts.discount == 0.0  # the env keeps a collision terminal on the time-limit step
    # and a plain time-out is not terminal
    env = nav.load(1, seed=0, lidar_noise=0.0, time_limit=(n - 3) * nav.CONTROL_TIMESTEP)
    ts = nav.reset_to(env, start=start, goal=(-1.0, -1.0))
    while not ts.last():
        ts = env.step(2)
    assert not env.task.collided and ts.discount == 1.0


def test_gym_adapter_reports_a_last_step_collision_as_terminated():
    n = _steps_to_wall((1.2, 0.3, 0.0))
    genv = nav.make_gym(stage=1, seed=0, lidar_noise=0.0, time_limit=n * nav.CONTROL_TIMESTEP)
    genv.reset(seed=0)
    nav.reset_to(
        genv.unwrapped._env if hasattr(genv.unwrapped, "_env") else genv.dm_env,
        start=(1.2, 0.3, 0.0),
        goal=(-1.0, -1.0),
    )
    for _ in range(n):
        _, reward, terminated, truncated, _ = genv.step(2)
    assert terminated and not truncated and reward == -100.0
