"""Tests of the env's ROS-Gazebo profile options, episode timing, state and gym registration."""

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import repro.env as E
from repro.env import navigation as nav
from repro.schema import ENV_PROFILES

R = nav.WHEEL_RADIUS


def _rollout(env, actions):
    out = []
    for a in actions:
        ts = env.step(int(a))
        out.append(
            (
                E.flatten_observation(ts.observation).tobytes(),
                ts.reward,
                ts.discount,
                int(ts.step_type),
                env.physics.robot_position().tobytes(),
                env.ticks,
            )
        )
    return out


# --- profiles and options ----------------------------------------------------------------


def test_profile_defaults_and_overrides():
    assert E.load().task.loop == ENV_PROFILES["ideal"]
    assert E.load(profile="ros_gazebo").task.loop == ENV_PROFILES["ros_gazebo"]
    task = E.load(profile="ros_gazebo", compute_latency=0.3, stop_on_goal=False).task
    assert task.loop.compute_latency == 0.3 and task.loop.stop_on_goal is False
    assert task.loop.beam_layout == "gazebo"  # the rest still from the profile
    assert E.load(beam_layout="gazebo").task.loop.compute_latency == 0.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"profile": "gazebo"}, "profile"),
        ({"compute_latency": -0.1}, "compute_latency"),
        ({"compute_latency": 0.1, "latency_jitter": 0.2}, "latency_jitter"),
        ({"latency_jitter": -0.01}, "latency_jitter"),
        ({"wheel_acceleration": -1.0}, "wheel_acceleration"),
        ({"compute_latency": float("nan")}, "compute_latency"),
        ({"compute_latency": "0.1"}, "compute_latency"),
        ({"beam_layout": "ring"}, "beam_layout"),
        ({"near_range": "inf"}, "near_range"),
        ({"collision_rule": "contact"}, "collision_rule"),
        ({"odometry": "gps"}, "odometry"),
        ({"stop_on_goal": 1}, "stop_on_goal"),
        ({"lidar_nosie": 0.0}, "lidar_nosie"),
    ],
)
def test_profile_validation(kwargs, match):
    with pytest.raises(ValueError, match=match) as info:
        E.load(**kwargs)
    assert "\n" not in str(info.value)


def test_named_constructors():
    for make, stage in ((E.walls, 1), (E.static_obstacles, 2), (E.moving_obstacles, 3)):
        env = make(seed=1, profile="ros_gazebo", lidar_noise=0.0)
        assert env.task.stage == stage and env.task.lidar_noise == 0.0
        assert isinstance(env, E.NavigationEnvironment)
        assert env.task.loop == ENV_PROFILES["ros_gazebo"]


# --- episode end and elapsed time ----------------------------------------------------------


def _steps_to_wall(**kw):
    env = E.load(lidar_noise=0.0, time_limit=1000.0, **kw)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for k in range(1, 60):
        if env.step(2).last():
            return k
    raise AssertionError("no collision")


def test_collision_on_the_time_limit_step_is_terminal():
    k = _steps_to_wall()
    env = E.load(lidar_noise=0.0, time_limit=k * E.CONTROL_TIMESTEP)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(k):
        ts = env.step(2)
    assert ts.last() and env.ticks == k and env.task.collided
    assert ts.discount == 0.0 and ts.reward == -100.0
    # A plain time-out (no collision) is a truncation.
    env = E.load(lidar_noise=0.0, time_limit=(k - 2) * E.CONTROL_TIMESTEP)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(k - 2):
        ts = env.step(2)
    assert ts.last() and ts.discount == 1.0 and not env.task.collided
    # The gym adapter sees the env's discount 0 as terminated.
    genv = E.make_gym(lidar_noise=0.0, time_limit=k * E.CONTROL_TIMESTEP)
    genv.reset(seed=0)
    E.reset_to(genv.dm_env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(k):
        _, _, terminated, truncated, info = genv.step(2)
    assert terminated and not truncated and info["collided"]


@pytest.mark.parametrize(
    "latency, span, steps, ticks", [(0.0, 1, 250, 250), (0.25, 2, 125, 250), (0.4, 3, 84, 252)]
)
def test_ticks_and_elapsed_time(latency, span, steps, ticks):
    env = E.load(lidar_noise=0.0, compute_latency=latency)
    env.reset()
    n = 0
    while True:
        before = env.ticks
        ts = env.step(0)  # a circle of radius 0.1 m: never collides
        n += 1
        assert env.ticks - before == span
        assert env.elapsed_time() == env.ticks * E.CONTROL_TIMESTEP
        if ts.last():
            break
    assert (n, env.ticks, env.step_count, ts.discount) == (steps, ticks, steps, 1.0)
    if latency == 0.0:
        assert env.elapsed_time() == steps * 0.2 == 50.0
    assert env.step(0).first() and env.ticks == 0 and env.elapsed_time() == 0.0


# --- compute latency ----------------------------------------------------------------------


def _turn_after_straight(latency):
    env = E.load(lidar_noise=0.0, compute_latency=latency, time_limit=1e6)
    env.reset()
    for _ in range(5):
        env.step(2)
    yaws = [env.physics.robot_yaw()]
    for _ in range(2):
        env.step(0)
        yaws.append(env.physics.robot_yaw())
    return np.diff(np.unwrap(yaws))


def test_latency_hand_computation():
    # C = 0.1: the first step of action 0 turns only during its last 0.1 s (the straight
    # command runs until T + C), the next one for 0.2 s (0.1 s of the running action 0 plus
    # 0.1 s after it is applied again). The velocity servos (kv 0.5, ~16 ms lag) lose the
    # same yaw on a turn onset in any timing: measured on the ideal step, and allowed for.
    ideal = _turn_after_straight(0.0)
    onset_loss = 1.5 * 0.2 - ideal[0]
    assert 0.0 < onset_loss < 0.04
    first, second = _turn_after_straight(0.1)
    assert first == pytest.approx(1.5 * 0.1 - onset_loss, abs=0.003)
    assert second == pytest.approx(1.5 * 0.2, abs=0.003)
    # Latency on the 0.01 s grid: 0.104 rounds to 0.10 and gives the same motion.
    np.testing.assert_array_equal(_turn_after_straight(0.104), [first, second])


def test_latency_jitter_from_task_rng():
    actions = np.random.RandomState(3).randint(5, size=120)
    kw = dict(compute_latency=0.2, latency_jitter=0.05, lidar_noise=0.0)
    a = _rollout(E.load(seed=4, **kw), actions)
    assert a == _rollout(E.load(seed=4, **kw), actions)
    assert a != _rollout(E.load(seed=5, **kw), actions)
    spans = np.diff([0] + [r[5] for r in a])
    assert set(spans[spans > 0]) == {1, 2}  # C in [0.15, 0.25]: one or two ticks
    # No jitter and no noise: the task RNG is not drawn from (the ideal task draws nothing).
    env = E.load(seed=4, compute_latency=0.2, lidar_noise=0.0)
    pos = env.task.random.get_state()[2]
    _rollout(env, actions[:20])
    assert env.task.random.get_state()[2] == pos


# --- sensing --------------------------------------------------------------------------------


def test_gazebo_beam_layout_geometry():
    angles = nav.BEAM_ANGLES["gazebo"]
    assert angles[0] == 0.0 and angles[23] == pytest.approx(2 * math.pi, abs=1e-5)
    assert angles[1] == pytest.approx(2 * math.pi / 23, abs=1e-6)
    env = E.load(beam_layout="gazebo", lidar_noise=0.0)
    env.reset()
    for x, y, yaw in [(0.0, 0.0, 0.0), (1.2, -0.7, 0.3), (-1.5, 1.5, 2.5), (0.3, 1.6, -1.0)]:
        env.physics.set_robot_pose(x, y, yaw)
        env.physics.forward()
        px, py = env.physics.named.data.site_xpos["lidar", :2]
        expected = []
        for a in angles:
            dx, dy = math.cos(yaw + a), math.sin(yaw + a)
            t = min(
                (math.copysign(E.ARENA_HALF_WIDTH, d) - p) / d
                for p, d in ((px, dx), (py, dy))
                if abs(d) > 1e-12
            )
            expected.append(min(max(t, 0.12), 3.5))
        np.testing.assert_allclose(env.physics.lidar(), expected, atol=0.01)
    uniform = E.load(lidar_noise=0.0)
    uniform.reset()
    ts = E.reset_to(env, start=(0.0, 0.0, 0.3), goal=(1.0, 1.0))
    assert ts.observation["lidar"][0] == pytest.approx(ts.observation["lidar"][23], abs=1e-3)
    assert not np.allclose(
        ts.observation["lidar"], E.reset_to(uniform, (0, 0, 0.3), (1, 1))[3]["lidar"]
    )


def test_near_range_no_hit():
    # LiDAR 0.072 m from the wall ahead: beams 0-3 (and 20-23) have true ranges < 0.12.
    start, goal = (1.81, 0.0, 0.0), (-1.0, -1.0)
    clip = E.reset_to(E.load(lidar_noise=0.0), start, goal).observation["lidar"]
    env = E.load(lidar_noise=0.0, near_range="no_hit")
    no_hit = E.reset_to(env, start, goal).observation["lidar"]
    raw = env.physics.lidar_raw()
    near = raw < 0.12
    assert near[[0, 1, 2, 3, 21, 22, 23]].all() and near.sum() == 7
    np.testing.assert_array_equal(clip[near], 0.12)
    np.testing.assert_array_equal(no_hit[near], 3.5)
    np.testing.assert_array_equal(no_hit[~near], clip[~near])
    assert no_hit[4] == pytest.approx(0.072 / math.cos(math.radians(60)))
    # With noise the far beams are noisy, the no-hit ones stay exactly 3.5 (Gazebo: inf).
    noisy = E.reset_to(E.load(seed=0, near_range="no_hit"), start, goal).observation["lidar"]
    np.testing.assert_array_equal(noisy[near], 3.5)


def test_scan_collision_rule():
    assert E.scan_collision(np.array([0.125, 1.0]), 0.13)
    assert E.scan_collision(np.array([0.12, 3.5]), 0.13)
    assert not E.scan_collision(np.array([0.13, 1.0]), 0.13)
    assert not E.scan_collision(np.array([0.0, 0.125]), 0.13)  # a 0 reading never counts
    assert not E.scan_collision(np.array([3.5] * 24), 0.13)
    # Contact alone does not end an episode under the scan rule.
    env = E.load(lidar_noise=0.0, collision_rule="scan", collision_range=0.0, time_limit=1e3)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    contacts = 0
    for _ in range(40):
        assert not env.step(2).last()
        contacts += env.physics.hazard_contact()
    assert contacts > 10 and not env.task.collided
    # ... while the same drive ends by contact under contact_or_range.
    assert _steps_to_wall(collision_range=0.0) < 40
    # The rule reads the returned scan: clipped at 0.12 it fires before any contact.
    env = E.load(lidar_noise=0.0, collision_rule="scan", time_limit=1e3)
    E.reset_to(env, start=(1.5, 0.0, 0.0), goal=(-1.0, -1.0))
    for _ in range(40):
        ts = env.step(2)
        if ts.last():
            break
    assert ts.last() and ts.discount == 0.0 and env.task.collided
    assert 0.0 < ts.observation["lidar"].min() < 0.13


# --- actuation and odometry ---------------------------------------------------------------


def test_wheel_acceleration_ramp():
    # Rim speeds: action 0 = (0.03, 0.27) m/s, action 4 = (0.27, 0.03). At 1 m/s^2 and
    # 30 Hz a reversal moves 1/30 m/s per update: 0.24 m/s takes 7.2 updates (~0.24 s).
    env = E.load(lidar_noise=0.0, wheel_acceleration=1.0, time_limit=1e6)
    env.reset()
    for _ in range(3):
        env.step(0)
    np.testing.assert_allclose(env.physics.data.ctrl * R, [0.03, 0.27], atol=1e-12)
    env.step(4)  # updates at substeps 0, 4, 7, 10, 14, 17 of this tick: 6/30 m/s
    np.testing.assert_allclose(env.physics.data.ctrl * R, [0.03 + 0.2, 0.27 - 0.2], atol=1e-12)
    env.step(4)  # two more updates reach the target (the 8th is partial)
    np.testing.assert_allclose(env.physics.data.ctrl * R, [0.27, 0.03], atol=1e-12)
    # The yaw rate during the first 0.2 s of the reversal is still mostly the old one.
    ideal = E.load(lidar_noise=0.0, time_limit=1e6)
    ideal.reset()
    for e in (env, ideal):
        E.reset_to(e, start=(0.0, 0.0, 0.0), goal=(-1.2, -1.2))
        for _ in range(3):
            e.step(0)
    turns = []
    for e in (env, ideal):
        y0 = e.physics.robot_yaw()
        e.step(4)
        turns.append(nav._wrap(e.physics.robot_yaw() - y0))
    # Hand integral of the ramp: +0.017 rad (servo lag adds a little); ideal: ~ -0.24.
    assert turns[1] < -0.2 and 0.0 < turns[0] < 0.06, turns


def test_ground_truth_odometry_30hz():
    env = E.load(lidar_noise=0.0, odometry="ground_truth_30hz", time_limit=1e6)
    ts = E.reset_to(env, start=(0.0, 0.0, 0.0), goal=(1.0, 0.7))
    assert ts.observation["distance"][0] == round(math.hypot(1.0, 0.7), 2)
    for a in (0, 0, 1, 2, 3):
        twin = E.load(lidar_noise=0.0, odometry="ground_truth_30hz", time_limit=1e6)
        E.set_state(twin, E.get_state(env))
        ts = env.step(a)
        # The last 30 Hz tick strictly before the scan is 1/6 s into the tick: substep 17.
        twin.task.before_step(a, twin.physics)
        twin.physics.step(17)
        (x, y), yaw = twin.physics.robot_position(), twin.physics.robot_yaw()
        heading = nav._wrap(math.atan2(0.7 - y, 1.0 - x) - yaw)
        assert ts.observation["heading"][0] == pytest.approx(round(heading, 2), abs=1e-12)
        assert ts.observation["distance"][0] == pytest.approx(
            round(math.hypot(1.0 - x, 0.7 - y), 2), abs=1e-12
        )
        for v in (ts.observation["heading"][0], ts.observation["distance"][0]):
            assert v == round(v, 2)
        np.testing.assert_allclose(env.task.odometry, [x, y, yaw], atol=1e-9)


def test_stop_on_goal():
    moved = {}
    for stop in (False, True):
        env = E.load(lidar_noise=0.0, compute_latency=0.1, stop_on_goal=stop, time_limit=1e6)
        E.reset_to(env, start=(0.0, 0.0, 0.0), goal=(0.4, 0.0))
        for _ in range(30):
            ts = env.step(2)
            if env.task.goal_reached:
                break
        assert ts.reward == 200.0
        if stop:
            np.testing.assert_array_equal(env.physics.data.ctrl, [0.0, 0.0])
        p0 = env.physics.robot_position()
        env.step(2)
        moved[stop] = float(np.linalg.norm(env.physics.robot_position() - p0))
    assert moved[False] == pytest.approx(0.15 * 0.2, rel=0.05)
    # Standing for C = 0.1 s (and the servo's spin-up), then 0.1 s at 0.15 m/s.
    assert 0.010 < moved[True] < 0.015


# --- state -------------------------------------------------------------------------------


@pytest.mark.parametrize("stage", [1, 3])
def test_state_round_trip_ros_gazebo(stage):
    actions = np.random.RandomState(8).randint(5, size=220)
    env = E.load(stage=stage, seed=6, profile="ros_gazebo")
    env.reset()
    _rollout(env, actions[:90])
    state = E.get_state(env)
    assert state["environment"]["ticks"] == env.ticks
    expected = _rollout(env, actions[90:])
    fresh = E.load(stage=stage, seed=123, profile="ros_gazebo")
    E.set_state(fresh, state)
    assert _rollout(fresh, actions[90:]) == expected


def test_old_state_dicts_load():
    actions = np.random.RandomState(1).randint(5, size=80)
    env = E.load(seed=2)
    env.reset()
    _rollout(env, actions[:40])
    state = E.get_state(env)
    # The format written before the profile: previous_goal, no ticks, no rim speeds.
    state["task"]["previous_goal"] = np.array([0.6, 0.0])
    del state["task"]["rim_target"], state["task"]["rim_speed"], state["environment"]["ticks"]
    expected = _rollout(env, actions[40:])
    fresh = E.load(seed=9)
    E.set_state(fresh, state)
    assert _rollout(fresh, actions[40:]) == expected


# --- start poses ------------------------------------------------------------------------


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_sample_start_pose(stage):
    rng = np.random.RandomState(0)
    goal = (0.6, 0.0)
    poses = np.array([E.sample_start_pose(rng, goal, stage) for _ in range(3000)])
    x, y, yaw = poses.T
    assert np.all(np.abs(x) <= 1.55) and np.all(np.abs(y) <= 1.55)
    assert np.all(np.hypot(x - goal[0], y - goal[1]) >= 0.3)
    if stage > 1:
        for ox, oy in nav.OBSTACLE_POSITIONS:
            assert np.all(np.hypot(x - ox, y - oy) >= 0.45)
    assert np.all((yaw >= -math.pi) & (yaw < math.pi))
    assert x.min() < -1.4 and x.max() > 1.4 and yaw.min() < -3.0 and yaw.max() > 3.0
    a, b = np.random.RandomState(5), np.random.RandomState(5)
    assert [E.sample_start_pose(a, goal, stage) for _ in range(5)] == [
        E.sample_start_pose(b, goal, stage) for _ in range(5)
    ]
    with pytest.raises(ValueError):
        E.sample_start_pose(rng, goal, 4)


# --- gymnasium ---------------------------------------------------------------------------


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped")
@pytest.mark.filterwarnings("ignore:.*env.get_wrapper_attr")
def test_gym_registration_and_info():
    assert set(E.GYM_IDS.values()) <= set(gymnasium.registry)
    env = gymnasium.make("repro/NavStage1-v0", profile="ros_gazebo", lidar_noise=0.0)
    dm_env = env.get_wrapper_attr("dm_env")
    assert dm_env.task.loop == ENV_PROFILES["ros_gazebo"]
    assert dm_env.task.lidar_noise == 0.0
    assert env.metadata["render_fps"] == 5
    high = env.observation_space.high
    assert np.all(np.isfinite(high)) and high[-1] == np.float32(E.MAX_GOAL_DISTANCE)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert info["is_success"] is False and info["goals_reached"] == 0
    dm_env.task.set_next_episode(start=(0.0, 0.0, 0.0), goal=(0.4, 0.0))
    env.reset()
    for _ in range(30):
        obs, reward, terminated, truncated, info = env.step(2)
        if info["is_success"]:
            break
    assert info["is_success"] and info["goals_reached"] == 1 and not info["collided"]
    obs, reward, terminated, truncated, info = env.step(2)
    assert not info["is_success"] and info["goals_reached"] == 1
    assert gymnasium.make("repro/NavStage3-v0").get_wrapper_attr("dm_env").task.stage == 3


def test_gazebo_model_xml():
    xml = E.get_model_xml(1, "gazebo")
    assert xml != E.get_model_xml(1) and xml.count("zaxis=") == 24
    with pytest.raises(ValueError, match="beam_layout"):
        E.get_model_xml(1, "ring")


def test_task_config_profile_fields():
    from repro.config import ConfigError, TaskConfig, make_run_config

    task = TaskConfig(profile="ros_gazebo", compute_latency=0.3)
    assert task.env_options()["profile"] == "ros_gazebo"
    env = E.load(task.stage, seed=0, time_limit=task.time_limit, **task.env_options())
    assert env.task.loop == task.profile_options()
    assert env.task.loop.compute_latency == 0.3 and env.task.loop.beam_layout == "gazebo"
    assert TaskConfig().env_options() == {
        "lidar_noise": 0.01,
        "collision_penalty": -100.0,
        "goal_reward": 200.0,
    }
    for bad in ({"profile": "x"}, {"compute_latency": -1.0}, {"near_range": "inf"}):
        with pytest.raises(ConfigError):
            TaskConfig(**bad)
    # Ideal configs serialise as before the profile fields existed; others carry them.
    assert "profile" not in make_run_config("dqn").to_dict()["task"]
    d = make_run_config("dqn", task={"profile": "ros_gazebo"}).to_dict()["task"]
    assert d["profile"] == "ros_gazebo" and "compute_latency" not in d


def test_physics_chunks_equal_plain_mujoco_steps():
    # The loop's control step runs in chunks between 30 Hz controller updates, with the rays
    # off until the last chunk: the simulator must end exactly where plain mj_step calls with
    # every sensor on take it (sensor values do not feed back into the dynamics).
    states = []
    for chunked in (False, True):
        env = E.load(stage=2, lidar_noise=0.0, time_limit=1e6)
        E.reset_to(env, start=(0.0, 0.0, 0.3), goal=(1.2, 1.2))
        physics = env.physics
        m, d = physics.model.ptr, physics.data.ptr
        for speeds, lengths in (((6.0, 2.0), (3, 1, 4)), ((1.0, 7.0), (2, 5, 1, 12))):
            physics.set_wheel_speeds(*speeds)
            if chunked:
                with physics.chunks() as chunk:
                    for i, n in enumerate(lengths):
                        chunk(n, last=i == len(lengths) - 1)
            else:
                nav.mujoco.mj_step(m, d, sum(lengths))
                nav.mujoco.mj_step1(m, d)  # positions and sensors of the final state
        assert not m.opt.disableflags & nav._SENSOR_BIT  # the rays are back on
        arrays = (d.qpos, d.qvel, d.sensordata, d.xpos, d.time)
        states.append([np.asarray(a).tobytes() for a in arrays])
    assert states[0] == states[1]
