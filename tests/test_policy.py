"""Policies: a committed agent as a Policy reproduces its recorded evaluation; the heading rule."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import repro
from repro import env as nav
from repro.agents.policy import HeadingRule, skip_or_decide
from repro.config import make_run_config
from repro.evaluate import evaluate, make_cases

torch.set_num_threads(1)
RUN = Path(__file__).resolve().parents[1] / "data" / "runs" / "dqn_gru_skip" / "seed0"


def test_the_skip_rule_repeats_between_decision_steps():
    decide = iter([3, 1]).__next__
    actions, prev = [], 0
    for t in range(12):
        prev = skip_or_decide(t, prev, 10, decide)
        actions.append(prev)
    assert actions == [3] * 10 + [1, 1]


@pytest.mark.skipif(not (RUN / "checkpoint_3000.pt").exists(), reason="no committed run")
def test_load_policy_reproduces_the_recorded_evaluation_of_a_committed_run():
    policy = repro.load_policy(RUN, 3000)
    cases = make_cases(5, policy.config.eval_seed)
    results, _ = evaluate(policy, policy.config.task, cases, policy.config.eval_seed)
    recorded = pd.read_csv(RUN / "eval_3000.csv").head(5)
    pd.testing.assert_frame_equal(results, recorded, check_dtype=False)
    assert policy.q_values().shape == (5,)


@pytest.mark.skipif(not (RUN / "checkpoint_3000.pt").exists(), reason="no committed run")
def test_predict_follows_the_stable_baselines3_convention():
    policy = repro.load_policy(RUN, 3000)
    env = nav.make_gym(seed=0)
    obs, _ = env.reset(seed=0)
    a0, _ = policy.predict(obs[None], episode_start=np.array([True]))
    assert a0.shape == (1,) and a0[0] == repro.load_policy(RUN, 3000).reset(obs)
    for _ in range(12):  # skip 10: the action changes only on decision steps
        obs, *_ = env.step(int(a0[0]))
        a, _ = policy.predict(obs[None], episode_start=np.array([False]))
    assert policy.t == 13


def test_heading_rule_turns_toward_the_goal():
    rule = HeadingRule()
    obs = np.zeros(26, dtype=np.float32)
    for phi, action in [(0.0, 2), (math.pi / 8, 1), (math.pi / 2, 0), (-0.3, 3), (-3.0, 4)]:
        obs[24] = phi
        assert rule.reset(obs) == action


def test_heading_rule_solves_the_ideal_task_from_the_origin():
    # The reference that motivated the ROS-Gazebo profile: 100% in the exact, synchronous task.
    task = make_run_config("dqn").task
    cases = make_cases(10, 20_240_001)
    results, _ = evaluate(HeadingRule(), task, cases, 20_240_001)
    assert results["success"].all()
    slow, _ = evaluate(HeadingRule(action_skip=10), task, cases, 20_240_001)
    assert (
        slow.loc[slow["success"] == 1, "time_to_goal_s"].mean() > results["time_to_goal_s"].mean()
    )


def test_stable_baselines3_tools_work_on_the_registered_env_and_a_policy():
    # The bench extra's tools: SB3's evaluate_policy drives a gym env with our Policy, and a
    # 1,000-step PPO run trains on the registered id.
    sb3 = pytest.importorskip("stable_baselines3")
    import gymnasium
    from stable_baselines3.common.evaluation import evaluate_policy

    import repro.env  # noqa: F401 (registers the ids)

    env = gymnasium.make("repro/NavStage1-v0", profile="ros_gazebo")
    assert env.metadata["render_fps"] == 5
    mean, _ = evaluate_policy(HeadingRule(), env, n_eval_episodes=2, deterministic=True)
    assert mean > 0  # the rule reaches goals (+200 each) within the episode
    model = sb3.PPO("MlpPolicy", gymnasium.make("repro/NavStage1-v0"), n_steps=256, seed=0)
    model.learn(total_timesteps=1000)
    assert model.num_timesteps >= 1000


def test_a_policy_called_before_its_reset_says_so():
    with pytest.raises(RuntimeError, match=r"policy.reset\(first_observation\)"):
        HeadingRule()(np.zeros(26, dtype=np.float32))


@pytest.mark.skipif(not (RUN / "checkpoint_3000.pt").exists(), reason="no committed run")
def test_predict_drives_a_vectorised_env_with_a_window_and_skip_counter_per_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    seeds = (0, 1, 2)
    venv = DummyVecEnv([lambda s=s: nav.make_gym(seed=s) for s in seeds])
    venv.seed(0)
    policy = repro.load_policy(RUN, 3000)  # skip 10, a window of 4
    alone = [repro.load_policy(RUN, 3000) for _ in seeds]
    obs = venv.reset()
    starts = np.ones(len(seeds), dtype=bool)
    for _ in range(40):
        actions, _ = policy.predict(obs, episode_start=starts)
        expected = [p.reset(o) if s else p(o) for p, o, s in zip(alone, obs, starts, strict=True)]
        assert actions.tolist() == expected
        obs, _, starts, _ = venv.step(actions)
    with pytest.raises(ValueError, match="greedy"):
        policy.predict(obs, episode_start=starts, deterministic=False)
