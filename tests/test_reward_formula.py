"""The shaping reward against the ROBOTIS expression itself (not its closed form).

turtlebot3_machine_learning, stage 1, ``setReward``: for each action i,
``angle = -pi/4 + heading + (pi/8 * i) + pi/2`` and
``tr = 1 - 4 * |0.5 - modf(0.25 + 0.5 * angle % (2 pi) / pi)[0]|``, then
``reward = round(tr[action] * 5, 2) * 2 ** (current_distance / goal_distance)``; heading is the
angle to the goal minus the yaw, action 0 is +1.5 rad/s (reference facts, section 1).
"""

import math

import numpy as np
import pytest

from repro import env as nav


def robotis_reward(heading, current_distance, action, goal_distance):
    yaw_reward = []
    for i in range(5):
        angle = -math.pi / 4 + heading + (math.pi / 8 * i) + math.pi / 2
        tr = 1 - 4 * math.fabs(0.5 - math.modf(0.25 + 0.5 * angle % (2 * math.pi) / math.pi)[0])
        yaw_reward.append(tr)
    distance_rate = 2 ** (current_distance / goal_distance)
    return round(yaw_reward[action] * 5, 2) * distance_rate, yaw_reward[action]


def _near_a_rounding_tie(tr):
    x = 500 * tr  # round(5 tr, 2): ties at x.5
    return abs(x - math.floor(x) - 0.5) < 1e-6


def test_shaping_reward_is_the_robotis_expression_on_random_samples():
    rng = np.random.default_rng(20240613)
    checked = 0
    for _ in range(20000):
        heading = float(rng.uniform(-math.pi, math.pi))
        action = int(rng.integers(0, 5))
        distance, goal_distance = float(rng.uniform(0, 3)), float(rng.uniform(0.2, 3))
        expected, tr = robotis_reward(heading, distance, action, goal_distance)
        if _near_a_rounding_tie(tr):
            continue
        assert nav.shaping_reward(heading, distance, action, goal_distance) == (
            pytest.approx(expected, rel=1e-12, abs=1e-12)
        ), (heading, action, distance, goal_distance)
        checked += 1
    assert checked > 19000
    # the yaw term alone: best straight at the goal with action 2, worst facing away
    assert robotis_reward(0.0, 0.0, 2, 1.0)[1] == 1.0
    assert robotis_reward(math.pi, 0.0, 2, 1.0)[1] == -1.0
    # heading +pi/8 (goal to the left): action 1 (+0.75 rad/s, turn left) is best
    assert max(range(5), key=lambda a: robotis_reward(math.pi / 8, 0, a, 1)[1]) == 1


def test_the_env_pays_the_robotis_reward_of_its_own_observation():
    env = nav.load(1, seed=3)
    ts = env.reset()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(60):
        action = int(rng.integers(0, 5))
        goals = env.task.goals_reached
        ts = env.step(action)
        if ts.last() or env.task.goals_reached != goals:
            break
        obs = ts.observation
        heading, distance = float(obs["heading"][0]), float(obs["distance"][0])
        expected, tr = robotis_reward(heading, distance, action, env.task.goal_distance)
        if not _near_a_rounding_tie(tr):
            assert ts.reward == pytest.approx(expected, rel=1e-12, abs=1e-12)
            checked += 1
    assert checked >= 10
