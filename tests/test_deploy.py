"""repro.deploy: a LaserScan, a pose and a goal to the policy's observation, an action to a
Twist; checked by replaying evaluation cases through full-resolution scans of the simulator."""

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from repro import env as nav
from repro import load_policy
from repro.deploy import Observer, twist
from repro.evaluate import make_cases

RUN = Path(__file__).resolve().parents[1] / "data" / "runs" / "dqn_gru" / "seed0"
SAMPLES = 360  # an LDS-01 scan: one sample per degree


def full_scan(physics) -> np.ndarray:
    """A 360-sample scan from the LiDAR's origin, CCW from the heading (inf: no return)."""
    m, d = physics.model.ptr, physics.data.ptr
    site = m.site("lidar_00").id
    origin, yaw = d.site_xpos[site].copy(), physics.robot_yaw()
    geom = np.zeros(1, np.int32)
    out = np.empty(SAMPLES)
    for k in range(SAMPLES):
        a = yaw + 2 * math.pi * k / SAMPLES
        r = mujoco.mj_ray(m, d, origin, np.array([math.cos(a), math.sin(a), 0.0]), None, 1,
                          m.site_bodyid[site], geom)  # fmt: skip
        out[k] = r if 0 <= r <= nav.LIDAR_MAX_RANGE else math.inf
    return out


def test_a_replayed_evaluation_through_the_mapping_takes_the_same_actions():
    if not (RUN / "checkpoint_3000.pt").exists():
        pytest.skip(f"no committed {RUN}")
    sim_policy, robot_policy = load_policy(RUN, 3000), load_policy(RUN, 3000)
    task = dataclasses.replace(sim_policy.config.task, lidar_noise=0.0)  # scans are exact
    observer = Observer.for_policy(robot_policy)
    env = nav.load(task.stage, seed=0, time_limit=task.time_limit, **task.env_options())
    steps = 0
    for goal in make_cases(5, 20_240_001):
        ts = nav.reset_to(env, start=(0.0, 0.0, 0.0), goal=tuple(goal))
        first = True
        while True:
            obs = nav.flatten_observation(ts.observation)
            pose, target = env.task.odometry, env.task.goal
            mapped = observer.observation(full_scan(env.physics), 0.0, 2 * math.pi / SAMPLES,
                                          pose, target)  # fmt: skip
            np.testing.assert_allclose(mapped[:24], obs[:24], atol=1e-4)
            assert (mapped[24], mapped[25]) == (obs[24], obs[25])
            a = sim_policy.reset(obs) if first else sim_policy(obs)
            b = robot_policy.reset(mapped) if first else robot_policy(mapped)
            assert a == b
            first, steps = False, steps + 1
            ts = env.step(a)
            if ts.last() or env.task.goals_reached:
                break
    assert steps > 100


def test_scan_values_map_as_robotis_maps_them():
    ranges = np.full(360, 2.0)
    ranges[0], ranges[15], ranges[30], ranges[45] = np.inf, np.nan, 0.05, 5.0
    clip = Observer("uniform", "clip").ranges(ranges, 0.0, math.radians(1))
    assert clip[:4].tolist() == [3.5, 0.12, 0.12, 3.5] and clip[4] == 2.0
    no_hit = Observer("uniform", "no_hit").ranges(ranges, 0.0, math.radians(1))
    assert no_hit[:4].tolist() == [3.5, 3.5, 3.5, 3.5]
    # A scan that starts behind the robot (angle_min = -pi) is read at the same directions.
    shifted = Observer().ranges(np.roll(ranges, 180), -math.pi, math.radians(1))
    assert shifted.tolist() == clip.tolist()
    # The Gazebo layout takes the nearest sample of each of its 24 directions.
    gazebo = Observer("gazebo").ranges(np.arange(360) / 100 + 0.2, 0.0, math.radians(1))
    expected = [
        min(round(math.degrees(a)) % 360 / 100 + 0.2, 3.5) for a in nav.BEAM_ANGLES["gazebo"]
    ]
    assert gazebo == pytest.approx(expected)
    with pytest.raises(ValueError, match="angle_increment"):
        Observer().ranges([1.0], 0.0, 0.0)


def test_goal_terms_and_twists():
    heading, distance = Observer().goal_terms((0.0, 0.0, 3.0), (-1.0, 0.1))
    assert heading == pytest.approx(math.atan2(0.1, -1.0) - 3.0) and -math.pi <= heading <= math.pi
    assert distance == pytest.approx(math.hypot(1.0, 0.1))
    assert Observer(rounded=True).goal_terms((0, 0, 0), (1.234, 0))[1] == 1.23
    assert [twist(a) for a in (0, 2, 4)] == [(0.15, 1.5), (0.15, 0.0), (0.15, -1.5)]
    with pytest.raises(ValueError, match="action"):
        twist(5)
