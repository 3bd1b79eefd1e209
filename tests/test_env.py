"""Tests of the TurtleBot3 navigation environment (repro.env)."""

import math
import os

import gymnasium
import numpy as np
import pytest
from dm_env import StepType, specs
from gymnasium.utils.env_checker import check_env

import repro.env as E
from repro.env import navigation as nav


def _run(env, actions):
    """Steps `env`; returns flat observations, rewards (nan on resets), discounts, types."""
    obs, rewards, discounts, types = [], [], [], []
    for a in actions:
        ts = env.step(int(a))
        obs.append(E.flatten_observation(ts.observation))
        rewards.append(np.nan if ts.reward is None else ts.reward)
        discounts.append(np.nan if ts.discount is None else ts.discount)
        types.append(int(ts.step_type))
    return np.array(obs), np.array(rewards), np.array(discounts), np.array(types)


def _yaw_unwrapped(env, action, steps):
    yaws = [env.physics.robot_yaw()]
    for _ in range(steps):
        env.step(action)
        yaws.append(env.physics.robot_yaw())
    return np.unwrap(yaws)


# --- specs ------------------------------------------------------------------------------


def test_specs_and_constants():
    env = E.load()
    spec = env.action_spec()
    assert isinstance(spec, specs.DiscreteArray) and spec.num_values == E.NUM_ACTIONS == 5
    obs_spec = env.observation_spec()
    assert list(obs_spec) == ["lidar", "heading", "distance"]
    assert obs_spec["lidar"].shape == (24,)
    assert env.control_timestep() == pytest.approx(E.CONTROL_TIMESTEP)
    assert E.ANGULAR_VELOCITIES == (1.5, 0.75, 0.0, -0.75, -1.5)
    assert E.LINEAR_VELOCITY == 0.15 and E.OBS_DIM == 26
    ts = env.reset()
    assert ts.step_type == StepType.FIRST
    for key, s in obs_spec.items():
        s.validate(ts.observation[key])
    flat = E.flatten_observation(ts.observation)
    assert flat.dtype == np.float32 and flat.shape == (26,)
    np.testing.assert_allclose(flat[:24], ts.observation["lidar"], rtol=1e-6)
    assert flat[24] == pytest.approx(0.0) and flat[25] == pytest.approx(0.6)  # first goal
    np.testing.assert_array_equal(env.task.goal, [0.6, 0.0])
    np.testing.assert_allclose(env.physics.robot_position(), [0.0, 0.0], atol=1e-12)


def test_bad_inputs_raise():
    env = E.load()
    env.reset()
    for bad in (5, -1, 1.0, True, np.bool_(False), float("nan"), np.array([1]), "1", None):
        with pytest.raises(ValueError, match="0..4"):
            env.step(bad)
    for good in (1, np.int64(3), np.int32(0), np.array(2), np.uint8(4)):
        env.step(good)
    with pytest.raises(ValueError, match=r"\(1, 2, 3\)"):
        E.load(stage=4)
    with pytest.raises(ValueError, match="lidar_noise"):
        E.load(lidar_nosie=0.0)
    with pytest.raises(ValueError):
        E.load(lidar_noise=-1.0)


# --- determinism, state ---------------------------------------------------------------


def test_determinism_same_seed():
    actions = np.random.RandomState(7).randint(5, size=500)
    a = _run(E.load(seed=11), actions)
    b = _run(E.load(seed=11), actions)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = _run(E.load(seed=12), actions)  # noise differs with the seed
    assert not np.array_equal(a[0], c[0])


@pytest.mark.parametrize("stage", [1, 3])
def test_get_set_state_round_trip(stage):
    actions = np.random.RandomState(3).randint(5, size=200)
    env = E.load(stage=stage, seed=5)
    env.reset()
    _run(env, actions[:100])
    state = E.get_state(env)

    # Only plain, pickle-free types.
    def check(v):
        if isinstance(v, dict):
            for x in v.values():
                check(x)
        else:
            assert isinstance(v, (np.ndarray, int, float, bool, str, list)), type(v)

    check(state)
    expected = _run(env, actions[100:])
    fresh = E.load(stage=stage, seed=999)  # another seed: the random state must be restored
    E.set_state(fresh, state)
    got = _run(fresh, actions[100:])
    for x, y in zip(expected, got, strict=True):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError):
        E.set_state(E.load(stage=2 if stage != 2 else 1), state)


# --- sensors, kinematics ---------------------------------------------------------------


LIDAR_OFFSET = (-0.032, 0.0)  # the LDS-01 mount in the robot frame (x, y), m [ROBOTIS]


def lidar_position(env) -> np.ndarray:
    """World (x, y) of the model's LiDAR site."""
    return env.physics.named.data.site_xpos["lidar", :2].copy()


def _analytic_ranges(lidar_xy, yaw, cylinders):
    out = []
    px, py = lidar_xy
    for k in range(24):
        ang = yaw + math.radians(15 * k)
        dx, dy = math.cos(ang), math.sin(ang)
        ts = []
        for p, d in ((px, dx), (py, dy)):
            if abs(d) > 1e-12:
                ts.append(((math.copysign(1.85, d)) - p) / d)
        best = min(t for t in ts if t > 0)
        for cx, cy in cylinders:
            # |p + t d - c| = r, d unit.
            ox, oy = px - cx, py - cy
            b = ox * dx + oy * dy
            c = ox * ox + oy * oy - 0.15**2
            disc = b * b - c
            if disc >= 0:
                t = -b - math.sqrt(disc)
                if t > 0:
                    best = min(best, t)
        out.append(min(max(best, 0.12), 3.5))
    return np.array(out)


@pytest.mark.parametrize(
    "stage, poses",
    [
        (1, [(0.0, 0.0, 0.0), (1.2, -0.7, 0.3), (-1.5, 1.5, 2.5), (0.3, 1.6, -1.0)]),
        (2, [(0.0, 0.0, 0.4), (0.6, 0.0, 1.2), (-1.2, -0.2, -0.7), (1.3, 1.3, 3.0)]),
    ],
)
def test_lidar_geometry(stage, poses):
    env = E.load(stage=stage, lidar_noise=0.0)
    env.reset()
    cylinders = nav.OBSTACLE_POSITIONS if stage == 2 else ()
    for x, y, yaw in poses:
        env.physics.set_robot_pose(x, y, yaw)
        env.physics.forward()
        c, s = math.cos(yaw), math.sin(yaw)
        lidar_xy = (x + c * LIDAR_OFFSET[0], y + s * LIDAR_OFFSET[0])
        np.testing.assert_allclose(lidar_position(env), lidar_xy, atol=1e-9)
        expected = _analytic_ranges(lidar_xy, yaw, cylinders)
        np.testing.assert_allclose(env.physics.lidar(), expected, atol=0.01)
        assert env.physics.lidar().shape == (24,)


def test_lidar_noise_option():
    env = E.load(seed=0, lidar_noise=0.01)
    ts = env.reset()
    clean = env.physics.lidar()
    diff = ts.observation["lidar"] - clean
    assert 0.002 < diff.std() < 0.02
    assert ts.observation["lidar"].min() >= 0.12 and ts.observation["lidar"].max() <= 3.5
    assert E.DEFAULT_TASK_OPTIONS["lidar_noise"] == 0.01


def test_straight_speed_and_yaw_rates():
    env = E.load(lidar_noise=0.0, time_limit=1e6)
    env.reset()
    for _ in range(2):  # let the wheel servos settle
        env.step(2)
    p0 = env.physics.robot_position()
    for _ in range(10):
        env.step(2)
    speed = np.linalg.norm(env.physics.robot_position() - p0) / 2.0
    assert speed == pytest.approx(0.15, rel=0.03)
    for action, omega in enumerate(E.ANGULAR_VELOCITIES):
        E.reset_to(env, start=(0.0, 0.0, 0.0), goal=(-1.2, -1.2))
        env.step(action)
        yaws = _yaw_unwrapped(env, action, 10)
        rate = (yaws[-1] - yaws[0]) / 2.0
        if omega == 0.0:
            assert abs(rate) < 0.01
        else:
            assert rate == pytest.approx(omega, rel=0.03)


def test_stable_random_actions():
    # 10,000 random control steps (collisions reset the episode): no PhysicsError.
    env = E.load(seed=1)
    env.reset()
    actions = np.random.RandomState(2).randint(5, size=10_000)
    for a in actions:
        env.step(int(a))
    assert np.all(np.isfinite(env.physics.data.qpos))


def test_odometry_drift_bound():
    # A full 50 s episode of random switching (the worst case for wheel slip), turning
    # left whenever a wall is ahead. Measured: 3.7 cm / 0.033 rad worst over 3 seeds.
    env = E.load(seed=0, lidar_noise=0.0)
    ts = env.reset()
    rng = np.random.RandomState(4)
    drift = yaw_drift = 0.0
    steps = 0
    while True:
        front = np.r_[ts.observation["lidar"][20:], ts.observation["lidar"][:5]]
        ts = env.step(0 if front.min() < 0.5 else int(rng.randint(5)))
        steps += 1
        odom = env.task.odometry
        drift = max(drift, float(np.linalg.norm(odom[:2] - env.physics.robot_position())))
        yaw_drift = max(yaw_drift, abs(nav._wrap(odom[2] - env.physics.robot_yaw())))
        if ts.last():
            break
    assert steps == 250 and not env.task.collided
    assert drift < 0.05 and yaw_drift < 0.05


# --- reward, episode flow ------------------------------------------------------------


def test_collision_ends_with_penalty():
    env = E.load(lidar_noise=0.0)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(30):
        ts = env.step(2)
        if ts.last():
            break
    assert ts.last() and ts.discount == 0.0 and ts.reward == -100.0
    assert env.task.collided
    assert env.step(2).first()
    assert not env.task.collided
    np.testing.assert_array_equal(env.task.goal, [-1.0, -1.0])  # the goal is kept
    np.testing.assert_allclose(env.physics.robot_position(), [0.0, 0.0], atol=1e-12)


def test_collision_by_contact_only():
    env = E.load(lidar_noise=0.0, collision_range=0.0)
    E.reset_to(env, start=(1.7, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(30):
        ts = env.step(2)
        if ts.last():
            break
    assert ts.last() and ts.discount == 0.0 and env.task.collided


def test_goal_reached_gives_reward_and_new_goal():
    env = E.load(lidar_noise=0.0)
    state_before = np.random.RandomState(0)
    env.task.random.set_state(state_before.get_state())
    E.reset_to(env, start=(0.0, 0.0, 0.0), goal=(0.4, 0.0))
    # reset_to must not consume the random state for the goal.
    assert env.task.random.get_state()[2] == state_before.get_state()[2]
    rewards = []
    for _ in range(20):
        ts = env.step(2)
        rewards.append(ts.reward)
        if ts.reward == 200.0:
            break
    assert rewards[-1] == 200.0 and ts.mid() and ts.discount == 1.0
    assert env.task.goals_reached == 1
    gx, gy = env.task.goal
    assert abs(gx - 0.4) >= 1.0 - 1e-9 or abs(gy) >= 1.0 - 1e-9
    assert min(abs(gx), abs(gy)) >= 0 and round(gx * 10) == pytest.approx(gx * 10)
    # Observation already refers to the new goal; D_g restarts from here.
    odom = env.task.odometry
    assert ts.observation["distance"][0] == pytest.approx(math.hypot(gx - odom[0], gy - odom[1]))
    assert env.task.goal_distance == pytest.approx(ts.observation["distance"][0])


def test_truncation_at_250_steps():
    env = E.load(lidar_noise=0.0)
    env.reset()
    for i in range(250):
        ts = env.step(0)  # circle of radius 0.1 m around (0, 0.1)
        if i < 249:
            assert ts.mid(), i
    assert ts.last() and ts.discount == 1.0 and not env.task.collided


def test_reward_closed_form():
    env = E.load(lidar_noise=0.0)
    rng = np.random.RandomState(0)
    checked = 0
    for _ in range(12):
        yaw = rng.uniform(-math.pi, math.pi)
        E.reset_to(env, start=(0.0, 0.0, yaw), goal=(1.0, 1.0))
        d_g = math.hypot(1.0, 1.0)
        for _ in range(3):
            a = int(rng.randint(5))
            ts = env.step(a)
            x, y, th = env.task.odometry
            phi = nav._wrap(math.atan2(1.0 - y, 1.0 - x) - th)
            d_c = math.hypot(1.0 - x, 1.0 - y)
            tr = 1 - 2 * abs(nav._wrap(phi + (a - 2) * math.pi / 8)) / math.pi
            assert ts.reward == pytest.approx(round(5 * tr, 2) * 2 ** (d_c / d_g), abs=1e-12)
            assert ts.observation["heading"][0] == pytest.approx(phi)
            checked += 1
    assert checked == 36
    # Sign convention: with the goal to the left, turning left (action 0) scores best.
    assert E.shaping_reward(math.pi / 4, 1.0, 0, 1.0) > E.shaping_reward(math.pi / 4, 1.0, 4, 1.0)


def test_sample_goal_rules():
    rng = np.random.RandomState(0)
    prev = E.FIRST_GOAL
    for _ in range(5000):
        gx, gy = E.sample_goal(rng, prev)
        assert -1.2 <= gx <= 1.2 and -1.2 <= gy <= 1.2
        assert round(gx * 10) == pytest.approx(gx * 10, abs=1e-9)
        assert round(gy * 10) == pytest.approx(gy * 10, abs=1e-9)
        for cx, cy in [(0.6, 0.6), (0.6, -0.6), (-0.6, 0.6), (-0.6, -0.6), (0.0, 0.0)]:
            assert not (abs(gx - cx) <= 0.4 + 1e-9 and abs(gy - cy) <= 0.4 + 1e-9)
        assert not (abs(gx - prev[0]) < 1 - 1e-9 and abs(gy - prev[1]) < 1 - 1e-9)
        prev = (gx, gy)
    a, b = np.random.RandomState(3), np.random.RandomState(3)
    assert [E.sample_goal(a, (0.6, 0.0)) for _ in range(20)] == [
        E.sample_goal(b, (0.6, 0.0)) for _ in range(20)
    ]


# --- rendering, gymnasium ----------------------------------------------------------------


def _gl_available():
    # The backend dm_control picked from MUJOCO_GL (repro.env sets it before importing).
    from dm_control import _render

    try:
        ctx = _render.Renderer(16, 16)
        ctx.free()
        return True, ""
    except Exception as exc:  # any failure to make a context means no usable backend
        return False, f"{type(exc).__name__}: {exc}"


def test_render_top_camera():
    ok, why = _gl_available()
    if not ok:
        pytest.skip(f"no OpenGL backend (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {why}")
    env = E.load(stage=2)
    env.reset()
    img = env.physics.render(240, 240, camera_id="top")
    assert img.shape == (240, 240, 3) and img.dtype == np.uint8
    assert img.std() > 5.0


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
@pytest.mark.filterwarnings("ignore:.*maximum value is infinity")
def test_gym_adapter():
    env = E.make_gym(seed=0)
    assert env.action_space == gymnasium.spaces.Discrete(5)
    assert env.observation_space.shape == (26,) and env.observation_space.dtype == np.float32
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (26,) and obs.dtype == np.float32
    # Collision -> terminated; time limit -> truncated.
    E.reset_to(env.dm_env, start=(1.6, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(30):
        obs, reward, terminated, truncated, _ = env.step(2)
        if terminated or truncated:
            break
    assert terminated and not truncated and reward == -100.0
    env.reset(seed=2)
    for _ in range(250):
        obs, reward, terminated, truncated, _ = env.step(0)
    assert truncated and not terminated
