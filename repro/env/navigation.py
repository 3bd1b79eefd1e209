"""TurtleBot3 LiDAR navigation (the ROBOTIS `turtlebot3_machine_learning` stages) in MuJoCo.

A Burger-sized differential-drive robot with a 24-beam LiDAR must reach goals spawned on a
grid in a walled square arena, the testbed of Kim, Nengroo & Har, "Reinforcement Learning
for Navigation of Mobile Robot with LiDAR". One control step is one LiDAR frame (0.2 s) in
the default "ideal" profile; `profile="ros_gazebo"` models the paper's asynchronous
ROS-Gazebo loop (compute latency, Gazebo beams and ranges, ROBOTIS collision rule, 30 Hz
acceleration limit and ground-truth odometry; see README_ENV.md).

Stages: 1 walls only (the paper's testbed); 2 adds four static cylinders at (+-0.6, +-0.6);
3 rotates those cylinders about the origin at 0.5 rad/s.

Actions (ROBOTIS order, which the reward is indexed by): action i turns at
``ANGULAR_VELOCITIES[i] = (+1.5, +0.75, 0, -0.75, -1.5)[i]`` rad/s at a constant 0.15 m/s.
The paper's Table II lists the same set with -1.5 first and prints -1.5 for action 5 too;
that is a typo (the set is symmetric), and its order is the mirror image of this one.
"""

import collections
import contextlib
import math
import os
import re

import dm_env
import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from repro.schema import (
    ARENA_HALF_WIDTH,
    CONTROL_TIMESTEP,
    ENV_PROFILE_OPTIONS,
    ENV_PROFILES,
    FIRST_GOAL,
    OBSTACLE_POSITIONS,
    OBSTACLE_RADIUS,
    START_POSE,
    TASK_DEFAULTS,
    TIME_LIMIT,
    LoopOptions,
    resolve_env_profile,
    time_limit_problem,
)

_XML_PATH = os.path.join(os.path.dirname(__file__), "turtlebot3.xml")

# Timing: one control step = one 5 Hz LiDAR frame (CONTROL_TIMESTEP, from repro.schema);
# 20 physics substeps of 10 ms each.
PHYSICS_TIMESTEP = 0.01
# gazebo_ros_diff_drive's updateRate (turtlebot3_burger.gazebo.xacro): the wheel-acceleration
# limit and the ground-truth /odom act at this rate (on the 0.01 s physics grid, see below).
DIFF_DRIVE_RATE = 30
DEFAULT_TIME_LIMIT = TIME_LIMIT

# Robot (TurtleBot3 Burger) and action set.
WHEEL_RADIUS = 0.033
WHEEL_SEPARATION = 0.160
LINEAR_VELOCITY = 0.15
ANGULAR_VELOCITIES = (1.5, 0.75, 0.0, -0.75, -1.5)
NUM_ACTIONS = len(ANGULAR_VELOCITIES)

# LiDAR (LDS-01 as used by the ROBOTIS example: 24 of its 360 beams).
NUM_BEAMS = 24
LIDAR_MIN_RANGE = 0.12
LIDAR_MAX_RANGE = 3.5
OBS_DIM = NUM_BEAMS + 2
# Beam directions (rad, CCW from the heading). "uniform": k * 15 deg. "gazebo": the
# lds_lfcd_sensor's 24 samples over [min_angle 0, max_angle 6.28319] (MultiRayShape::Init:
# yaw_i = i * (max - min) / (samples - 1)), so beams 0 and 23 both point forward.
GAZEBO_LIDAR_MAX_ANGLE = 6.28319
BEAM_ANGLES = {
    "uniform": tuple(math.radians(15 * k) for k in range(NUM_BEAMS)),
    "gazebo": tuple(k * GAZEBO_LIDAR_MAX_ANGLE / (NUM_BEAMS - 1) for k in range(NUM_BEAMS)),
}

# Arena (free space [-ARENA_HALF_WIDTH, ARENA_HALF_WIDTH]^2, from repro.schema) and goals
# (ROBOTIS stage 1 respawn rules).
MAX_GOAL_DISTANCE = 2.0 * math.sqrt(2.0) * ARENA_HALF_WIDTH
"""Upper bound of the distance observation: the diagonal of the free space (5.23 m)."""
START_CLEARANCE = 0.3  # sample_start_pose: metres from walls, goal and obstacle surfaces
OBSTACLE_ANGULAR_VELOCITY = 0.5  # stage 3, rad/s about the origin
STAGES = (1, 2, 3)

DEFAULT_TASK_OPTIONS = TASK_DEFAULTS
PROFILE_OPTIONS = ENV_PROFILE_OPTIONS
"""Options set by `profile` (defaults in `repro.schema.ENV_PROFILES`, sources in README)."""

# Wheel speed commands (rad/s) per action: w_l = (v - w L/2) / r, w_r = (v + w L/2) / r.
_WHEEL_SPEEDS = tuple(
    (
        (LINEAR_VELOCITY - w * WHEEL_SEPARATION / 2) / WHEEL_RADIUS,
        (LINEAR_VELOCITY + w * WHEEL_SEPARATION / 2) / WHEEL_RADIUS,
    )
    for w in ANGULAR_VELOCITIES
)
_SENSOR_BIT = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
_TWO_PI = 2.0 * math.pi


def _wrap(angle):
    """Wraps an angle to [-pi, pi] (float in, float out)."""
    return (angle + math.pi) % _TWO_PI - math.pi


def _stage_obstacles_xml(stage):
    """MJCF for the stage's cylinders: static world geoms (2) or a spinning body (3)."""
    if stage == 1:
        return ""
    # Cylinders float 1 mm above the floor: in stage 3 they must not rub on it.
    geoms = "\n".join(
        f'      <geom name="obstacle_{i}" class="env" type="cylinder" pos="{x} {y} 0.251" '
        f'size="{OBSTACLE_RADIUS} 0.25" material="obstacle"/>'
        for i, (x, y) in enumerate(OBSTACLE_POSITIONS)
    )
    if stage == 2:
        return f'    <body name="obstacles">\n{geoms}\n    </body>'
    # A frictionless vertical hinge with a huge armature spins at constant speed: nothing
    # exerts torque about it, and a bump from the robot (which ends the episode) barely
    # changes it. Cheaper than moving mocap bodies every substep.
    return (
        '    <body name="obstacles">\n'
        '      <joint name="obstacles" type="hinge" axis="0 0 1" armature="1000"/>\n'
        f"{geoms}\n    </body>"
    )


_SITE_ZAXIS = re.compile(r'(<site name="lidar_(\d\d)" pos="[^"]*" zaxis=")[^"]*(")')


def get_model_xml(stage=1, beam_layout="uniform"):
    """Returns the MJCF string of the given stage and beam layout ("uniform" or "gazebo")."""
    _check_stage(stage)
    if beam_layout not in BEAM_ANGLES:
        raise ValueError(f"Unknown beam_layout {beam_layout!r}; allowed are {tuple(BEAM_ANGLES)}.")
    with open(_XML_PATH) as f:
        xml = f.read()
    if beam_layout != "uniform":  # the file's own sites are the uniform layout

        def zaxis(match):
            angle = BEAM_ANGLES[beam_layout][int(match.group(2))]
            return f"{match.group(1)}{math.cos(angle)!r} {math.sin(angle)!r} 0{match.group(3)}"

        xml, n = _SITE_ZAXIS.subn(zaxis, xml)
        assert n == NUM_BEAMS, n
    return xml.replace("<!-- OBSTACLES -->", _stage_obstacles_xml(stage))


def _check_stage(stage):
    if not isinstance(stage, (int, np.integer)) or isinstance(stage, bool) or stage not in STAGES:
        raise ValueError(f"Unknown stage {stage!r}; allowed stages are {STAGES}.")


def _check_task_options(task_options):
    unknown = sorted(set(task_options) - set(DEFAULT_TASK_OPTIONS))
    if unknown:
        raise ValueError(
            f"Unknown task option(s) {unknown}; allowed options are {sorted(DEFAULT_TASK_OPTIONS)}."
        )
    options = dict(DEFAULT_TASK_OPTIONS)
    for key, value in task_options.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ValueError(f"Task option {key!r} must be a real number, got {value!r}.")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"Task option {key!r} must be finite, got {value!r}.")
        options[key] = value
    for key in ("lidar_noise", "goal_radius", "collision_range"):
        if options[key] < 0:
            raise ValueError(f"Task option {key!r} must be >= 0, got {options[key]!r}.")
    return options


def load(stage=1, seed=None, time_limit=DEFAULT_TIME_LIMIT, profile="ideal", **options):
    """Returns the navigation environment (a `control.Environment`) of a stage.

    Args:
      stage: 1 (walls), 2 (static cylinders) or 3 (rotating cylinders).
      seed: seed or `np.random.RandomState` of the task (goals, LiDAR noise, latency jitter).
      time_limit: episode length in simulated seconds (50 s = 250 LiDAR ticks); ends with
        discount 1 unless the last step collides.
      decision_limit (option): also end the episode so, after this many agent steps (None:
        no such limit; the ROBOTIS example's 501).
      profile: "ideal" (the synchronous task, the default) or "ros_gazebo" (the ROS-Gazebo
        loop of the paper); it only sets the defaults of `PROFILE_OPTIONS`.
      **options: task options (`DEFAULT_TASK_OPTIONS`) and profile options
        (`PROFILE_OPTIONS`); a profile option given here (not None) overrides the profile.

    Raises:
      ValueError: on an unknown stage, profile, option or option value.
    """
    _check_stage(stage)
    if problem := time_limit_problem(time_limit):
        raise ValueError(problem)
    decision_limit = options.pop("decision_limit", None)
    loop = resolve_env_profile(
        profile, **{k: options.pop(k) for k in PROFILE_OPTIONS if k in options}
    )
    task_options = _check_task_options(options)
    physics = Physics.from_xml_string(get_model_xml(stage, loop.beam_layout))
    task = Navigation(stage=stage, random=seed, loop=loop, **task_options)
    return NavigationEnvironment(physics, task, time_limit, decision_limit)


def walls(seed=None, time_limit=DEFAULT_TIME_LIMIT, profile="ideal", **options):
    """Stage 1, the paper's testbed: the walled 3.7 m square only. Same arguments as `load`."""
    return load(1, seed=seed, time_limit=time_limit, profile=profile, **options)


def static_obstacles(seed=None, time_limit=DEFAULT_TIME_LIMIT, profile="ideal", **options):
    """Stage 2: walls and four cylinders r = 0.15 m at (+-0.6, +-0.6). Arguments as `load`."""
    return load(2, seed=seed, time_limit=time_limit, profile=profile, **options)


def moving_obstacles(seed=None, time_limit=DEFAULT_TIME_LIMIT, profile="ideal", **options):
    """Stage 3: the stage-2 cylinders circle the origin at 0.5 rad/s. Arguments as `load`."""
    return load(3, seed=seed, time_limit=time_limit, profile=profile, **options)


class NavigationEnvironment(control.Environment):
    """`control.Environment` whose episodes are counted in LiDAR ticks and end terminally on
    a collision, also on the time-limit step.

    One `step` spans one tick (0.2 s) in the ideal task and more under compute latency
    (`Navigation.advance`). The episode is truncated (discount 1) at the first step whose
    scan tick reaches ``time_limit / CONTROL_TIMESTEP``, or whose agent step count reaches
    ``decision_limit`` when one is set; a collision gives discount 0 always.
    """

    def __init__(self, physics, task, time_limit=DEFAULT_TIME_LIMIT, decision_limit=None):
        super().__init__(physics, task, time_limit=time_limit, control_timestep=CONTROL_TIMESTEP)
        if decision_limit is not None and (
            isinstance(decision_limit, bool)
            or not isinstance(decision_limit, int)
            or decision_limit < 1
        ):
            raise ValueError(f"decision_limit must be an integer >= 1, got {decision_limit!r}.")
        self._decision_limit = decision_limit
        self._ticks = 0

    @property
    def ticks(self):
        """LiDAR ticks (of CONTROL_TIMESTEP) of simulated time since the episode began."""
        return self._ticks

    def elapsed_time(self):
        """Simulated seconds since the episode began: ``ticks * CONTROL_TIMESTEP``."""
        return self._ticks * CONTROL_TIMESTEP

    @property
    def step_count(self):
        """Agent steps taken in this episode."""
        return self._step_count

    @property
    def reset_next_step(self):
        """True when the next `step` starts a new episode (after LAST or before any reset)."""
        return self._reset_next_step

    @property
    def n_sub_steps(self):
        """Physics steps per LiDAR tick (20)."""
        return self._n_sub_steps

    def restore_counters(self, step_count, ticks, reset_next_step):
        """Sets the episode counters (for `repro.env.set_state`)."""
        self._step_count = int(step_count)
        self._ticks = int(ticks)
        self._reset_next_step = bool(reset_next_step)

    def reset(self):
        self._ticks = 0
        return super().reset()

    def step(self, action):
        if self._reset_next_step:
            return self.reset()
        task, physics = self._task, self._physics
        span = task.advance(action, physics, self._ticks, self._n_sub_steps)
        task.after_step(physics)
        reward = task.get_reward(physics)
        observation = task.get_observation(physics)
        if self._flat_observation:
            observation = control.flatten_observation(observation)
        self._step_count += 1
        self._ticks += span
        discount = task.get_termination(physics)
        if discount is None and (
            self._ticks >= self._step_limit
            or (self._decision_limit is not None and self._step_count >= self._decision_limit)
        ):
            discount = 1.0
        if discount is not None:
            self._reset_next_step = True
            return dm_env.TimeStep(dm_env.StepType.LAST, reward, discount, observation)
        return dm_env.TimeStep(dm_env.StepType.MID, reward, 1.0, observation)


class Physics(dm_mujoco.Physics):
    """Physics with robot accessors and a step that computes sensors once per call."""

    def _reload_from_data(self, data):
        super()._reload_from_data(data)
        # Cache raw views and indices once: the per-step code then does no name lookups.
        m, d = self.model.ptr, self.data.ptr
        self._m, self._d = m, d
        self._qpos = d.qpos
        self._qvel = d.qvel
        self._ctrl = d.ctrl
        self._sensordata = d.sensordata
        root = m.joint("root")
        self._root_qpos = int(root.qposadr[0])
        self._root_dof = int(root.dofadr[0])
        self._wheel_qpos = np.array(
            [m.jnt_qposadr[m.joint(n).id] for n in ("wheel_left", "wheel_right")]
        )
        self._wheel_left_qpos, self._wheel_right_qpos = (int(i) for i in self._wheel_qpos)
        self._goal_mocap = int(m.body("goal").mocapid[0])
        hazard = np.zeros(m.ngeom, dtype=bool)
        for i in range(m.ngeom):
            name = m.geom(i).name
            hazard[i] = name.startswith("wall") or name.startswith("obstacle")
        self._hazard_geom = hazard
        self._obstacle_joint = None
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "obstacles") >= 0:
            j = m.joint("obstacles")
            self._obstacle_joint = (int(j.qposadr[0]), int(j.dofadr[0]))
        assert m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4

    def step(self, nstep=1, sensors=True):
        """Advances `nstep` substeps; sensors (the 24 rays) are computed only at the end.

        Same contract as dm_control's legacy step (mj_step2, mj_step, then mj_step1 so that
        positions, contacts and sensors match the final qpos), but the rangefinders are
        disabled during the substeps, whose sensor values nobody reads. `sensors=False`
        also skips them at the end (a chunk of a step that ends between scans).
        """
        with self.chunks() as chunk:
            chunk(nstep, last=sensors)

    @contextlib.contextmanager
    def chunks(self):
        """``step`` in chunks with Python code between them (the loop's 30 Hz controller).

        Yields ``chunk(nstep, last=False)``. The MuJoCo calls are those of one
        ``step(nstep, sensors=last)`` per chunk, but the state is checked and the
        rangefinders are switched off once for the block, not once per chunk.
        """
        m, d = self._m, self._d

        def chunk(nstep, last=False):
            mujoco.mj_step2(m, d)
            if nstep > 1:
                mujoco.mj_step(m, d, nstep - 1)
            if last:
                m.opt.disableflags &= ~_SENSOR_BIT
            mujoco.mj_step1(m, d)

        with self.check_invalid_state():
            m.opt.disableflags |= _SENSOR_BIT
            try:
                yield chunk
            finally:
                m.opt.disableflags &= ~_SENSOR_BIT

    # Robot state (true, from the simulator).
    def robot_position(self):
        """True (x, y) of the wheel-axle midpoint (ROS base_footprint)."""
        return self._qpos[self._root_qpos : self._root_qpos + 2].copy()

    def robot_yaw(self):
        """True yaw (rad) of the chassis."""
        i = self._root_qpos + 3
        w, x, y, z = self._qpos[i : i + 4]
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def wheel_angles(self):
        """(left, right) wheel joint angles, rad (the encoders)."""
        return self._qpos[self._wheel_qpos].copy()

    def lidar_raw(self, out=None):
        """Noise-free ranges, no return mapped to the maximum range, not clipped below."""
        out = np.empty(NUM_BEAMS) if out is None else out
        np.copyto(out, self._sensordata[:NUM_BEAMS])
        # A rangefinder reads -1 when nothing is hit within its cutoff.
        out[out < 0.0] = LIDAR_MAX_RANGE
        return out

    def lidar(self):
        """Noise-free 24 ranges (m) along the layout's beams (`BEAM_ANGLES`), in [0.12, 3.5]."""
        return np.clip(self.lidar_raw(), LIDAR_MIN_RANGE, LIDAR_MAX_RANGE)

    def hazard_contact(self):
        """True if any robot geom touches a wall or an obstacle."""
        ncon = self._d.ncon
        if ncon == 0:
            return False
        return bool(self._hazard_geom[self._d.contact.geom].any())

    # Commands and placement.
    def set_wheel_speeds(self, left, right):
        self._ctrl[0] = left
        self._ctrl[1] = right

    def set_robot_pose(self, x, y, yaw):
        i = self._root_qpos
        self._qpos[i : i + 3] = (x, y, WHEEL_RADIUS)
        self._qpos[i + 3 : i + 7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        self._qvel[self._root_dof : self._root_dof + 6] = 0.0

    def set_goal_marker(self, x, y):
        self._d.mocap_pos[self._goal_mocap] = (x, y, 0.0)

    def start_obstacles(self):
        """Stage 3: sets the obstacle ring spinning (no-op in other stages)."""
        if self._obstacle_joint is not None:
            qpos_adr, dof_adr = self._obstacle_joint
            self._qpos[qpos_adr] = 0.0
            self._qvel[dof_adr] = OBSTACLE_ANGULAR_VELOCITY


def sample_goal(random_state, previous_goal):
    """Draws a goal with the ROBOTIS stage 1-3 respawn rule (a pure function of the state).

    Candidates lie on a 0.1 m grid in [-1.2, 1.2]^2. A candidate is rejected if it lies
    within 0.4 m on both axes of an obstacle site (+-0.6, +-0.6) or of the origin, or closer
    than 1 m on both axes to `previous_goal` (the goal being replaced); `previous_goal` may
    be None. The rule is the same in every stage.
    """
    if previous_goal is None:
        px = py = math.inf
    else:
        px, py = float(previous_goal[0]), float(previous_goal[1])
    while True:
        # Integer grid units keep the "<= 0.4 m" tests free of rounding error.
        ix = int(random_state.randint(-12, 13))
        iy = int(random_state.randint(-12, 13))
        if abs(ix) <= 4 and abs(iy) <= 4:
            continue
        if abs(abs(ix) - 6) <= 4 and abs(abs(iy) - 6) <= 4:
            continue
        gx, gy = ix / 10.0, iy / 10.0
        if round(abs(gx - px), 9) < 1.0 and round(abs(gy - py), 9) < 1.0:
            continue
        return gx, gy


def sample_start_pose(random_state, goal, stage=1):
    """Draws a start pose (x, y, yaw), a pure function of `random_state`.

    (x, y) is uniform over the points at least `START_CLEARANCE` (0.3 m) from the walls,
    from `goal` and, in stages 2 and 3, from the cylinder surfaces at their initial
    positions (rejection sampling); yaw is uniform in [-pi, pi).
    """
    _check_stage(stage)
    half = ARENA_HALF_WIDTH - START_CLEARANCE
    gx, gy = float(goal[0]), float(goal[1])
    obstacles = () if stage == 1 else OBSTACLE_POSITIONS
    min_obstacle = OBSTACLE_RADIUS + START_CLEARANCE
    while True:
        x = float(random_state.uniform(-half, half))
        y = float(random_state.uniform(-half, half))
        if math.hypot(x - gx, y - gy) < START_CLEARANCE:
            continue
        if any(math.hypot(x - ox, y - oy) < min_obstacle for ox, oy in obstacles):
            continue
        return x, y, float(random_state.uniform(-math.pi, math.pi))


def scan_collision(scan, collision_range):
    """ROBOTIS `getState`: ``collision_range > min(scan) > 0`` (a 0 reading never counts)."""
    m = float(np.min(scan))
    return 0.0 < m < collision_range


def _check_action(action):
    """Returns the action as a python int in 0..4 or raises ValueError."""
    if type(action) is int:  # the common case, fast
        a = action
    elif isinstance(action, np.integer):
        a = int(action)
    elif isinstance(action, np.ndarray) and action.ndim == 0 and action.dtype.kind in "iu":
        a = int(action)
    else:
        raise ValueError(
            f"Action must be an integer in 0..{NUM_ACTIONS - 1} (python int, numpy integer "
            f"or 0-d integer array), got {action!r} of type {type(action).__name__}."
        )
    if not 0 <= a < NUM_ACTIONS:
        raise ValueError(f"Action must be an integer in 0..{NUM_ACTIONS - 1}, got {a}.")
    return a


def _is_controller_substep(n):
    """True if a DIFF_DRIVE_RATE tick k / 30 s falls in ((n - 1) * 0.01, n * 0.01] s."""
    # Integer form of floor(t * 30) changing: substeps 0, 4, 7, 10, 14, 17, 20, ...
    return (DIFF_DRIVE_RATE * n) // 100 > (DIFF_DRIVE_RATE * (n - 1)) // 100


class Navigation(base.Task):
    """Goal-reaching with the ROBOTIS shaping reward; goals respawn, episodes go on.

    Observation: `lidar` (24,) ranges, `heading` (1,) = angle to goal minus yaw in
    [-pi, pi], `distance` (1,) to the goal, from the odometry pose (`odometry` option:
    wheel odometry, or the true pose at the last 30 Hz tick rounded to 0.01 as ROBOTIS).
    After a goal is reached the observation already refers to the new goal.

    Reward: collision_penalty on collision (episode ends, discount 0); goal_reward on
    reaching the goal (new goal, episode goes on); otherwise
    ``round(5 * tr_a, 2) * 2 ** (D_c / D_g)`` with ``tr_a = 1 - 2 |wrap(phi + (a-2) pi/8)| / pi``.
    The profile options (README_ENV.md) change timing, sensing and actuation.
    """

    def __init__(
        self,
        stage,
        lidar_noise,
        collision_penalty,
        goal_reward,
        goal_radius,
        collision_range,
        random=None,
        loop=None,
    ):
        super().__init__(random=random)
        self.stage = stage
        self.lidar_noise = lidar_noise
        self.collision_penalty = collision_penalty
        self.goal_reward = goal_reward
        self.goal_radius = goal_radius
        self.collision_range = collision_range
        if loop is None:
            loop = ENV_PROFILES["ideal"]
        if not isinstance(loop, LoopOptions):
            raise TypeError(f"loop must be a LoopOptions (resolve_env_profile), got {loop!r}")
        self.loop = loop
        """The resolved profile options (`LoopOptions`): timing, sensing and actuation."""
        self._synchronous = loop.synchronous
        self._raw = np.empty(NUM_BEAMS)
        self._scan = np.empty(NUM_BEAMS)
        self._pending_start = None
        self._pending_goal = None
        self.restart()

    # Cross-episode memory.
    def restart(self):
        """Forgets the goal history: the next episode starts with the first goal (0.6, 0)."""
        self.goal = np.array(FIRST_GOAL, dtype=float)
        self.goal_distance = 1.0
        self.odometry = np.array(START_POSE, dtype=float)
        self._wheels = np.zeros(2)
        self.goals_reached = 0
        self.goal_reached = False
        self.collided = False
        self._action = 2
        self._rim_target = np.zeros(2)
        self._rim_speed = np.zeros(2)
        self._reward = 0.0
        self._discount = None
        self._heading = 0.0
        self._distance = 0.0
        self._observation_stale = True

    def set_next_episode(self, start=None, goal=None):
        """Makes the next reset use this start pose (x, y, yaw) and/or goal (x, y)."""
        self._pending_start = None if start is None else tuple(float(v) for v in start)
        self._pending_goal = None if goal is None else np.array(goal, dtype=float)
        if self._pending_start is not None and len(self._pending_start) != 3:
            raise ValueError(f"start must be (x, y, yaw), got {start!r}.")
        if self._pending_goal is not None and self._pending_goal.shape != (2,):
            raise ValueError(f"goal must be (x, y), got {goal!r}.")

    # dm_control hooks.
    def action_spec(self, physics):
        return specs.DiscreteArray(NUM_ACTIONS, dtype=np.int64, name="action")

    def observation_spec(self, physics):
        return collections.OrderedDict(
            lidar=specs.BoundedArray(
                (NUM_BEAMS,), np.float64, LIDAR_MIN_RANGE, LIDAR_MAX_RANGE, name="lidar"
            ),
            heading=specs.BoundedArray((1,), np.float64, -math.pi, math.pi, name="heading"),
            distance=specs.BoundedArray((1,), np.float64, 0.0, MAX_GOAL_DISTANCE, name="distance"),
        )

    def initialize_episode(self, physics):
        # After a collision or timeout the original keeps the goal; only reset_to changes it.
        start = START_POSE if self._pending_start is None else self._pending_start
        if self._pending_goal is not None:
            self.goal = self._pending_goal
        self._pending_start = self._pending_goal = None
        physics.set_robot_pose(*start)
        physics.start_obstacles()
        physics.set_goal_marker(*self.goal)
        self.odometry = np.array(start, dtype=float)
        self._wheels = physics.wheel_angles()
        self._rim_target = np.zeros(2)  # the robot stands until the first command
        self._rim_speed = np.zeros(2)
        self.goals_reached = 0
        self.goal_reached = False
        self.collided = False
        self._discount = None
        self._reward = 0.0
        self._set_goal_distance()
        # Sensors are valid only after reset_context's mj_forward: scan lazily.
        self._observation_stale = True

    def before_step(self, action, physics):
        a = _check_action(action)
        self._action = a
        left, right = _WHEEL_SPEEDS[a]
        physics.set_wheel_speeds(left, right)

    def advance(self, action, physics, ticks, n_sub_steps):
        """Runs the physics of one agent step from scan tick `ticks`; returns the ticks spanned.

        The previous command runs for the compute latency C (drawn from [C - j, C + j] with
        the task's RNG when j > 0, rounded to the nearest 0.01 s physics step), then `action`
        is applied; the step ends at the first scan tick strictly after that. With C = 0 and
        no 30 Hz element this is the plain step: `before_step`, then one tick of physics.
        """
        if self._synchronous:
            self.before_step(action, physics)
            physics.step(n_sub_steps)
            return 1
        a = _check_action(action)
        latency, jitter = self.loop.compute_latency, self.loop.latency_jitter
        if jitter > 0.0:
            latency = float(self.random.uniform(latency - jitter, latency + jitter))
        s = s0 = ticks * n_sub_steps
        s_apply = s0 + int(round(latency / PHYSICS_TIMESTEP))
        end_tick = s_apply // n_sub_steps + 1
        s_end = end_tick * n_sub_steps
        wheel_odometry = self.loop.odometry == "wheel"
        # Odometry messages: the true pose at each 30 Hz tick strictly before the scan.
        pose = self.odometry.copy()
        applied = False
        with physics.chunks() as chunk:
            while s < s_end:
                if not applied and s == s_apply:
                    self._apply_command(a, physics)
                    applied = True
                if _is_controller_substep(s):
                    self._controller_update(physics)
                    if not wheel_odometry:
                        pose[:] = (*physics.robot_position(), physics.robot_yaw())
                nxt = s + 1
                while nxt < s_end and not _is_controller_substep(nxt) and nxt != s_apply:
                    nxt += 1
                chunk(nxt - s, last=nxt == s_end)
                s = nxt
                if wheel_odometry and s < s_end:  # after_step integrates the last chunk
                    self._update_odometry(physics)
        if not wheel_odometry:
            self.odometry = pose
        return end_tick - ticks

    def _apply_command(self, action, physics):
        # cmd_vel arrives: without an acceleration limit the servos get it at once (as the
        # ideal step); with one, the next 30 Hz controller update starts the ramp.
        self._action = action
        left, right = _WHEEL_SPEEDS[action]
        self._rim_target[:] = (left * WHEEL_RADIUS, right * WHEEL_RADIUS)
        if self.loop.wheel_acceleration == 0.0:
            physics.set_wheel_speeds(left, right)

    def _controller_update(self, physics):
        # gazebo_ros_diff_drive: the wheel rim speed command moves towards the target by at
        # most wheelAcceleration / updateRate per update (a rate limit on the set-point).
        if self.loop.wheel_acceleration == 0.0:
            return
        limit = self.loop.wheel_acceleration / DIFF_DRIVE_RATE
        speed = self._rim_speed
        for i, target in enumerate(self._rim_target.tolist()):  # floats: np.clip's bits, faster
            speed[i] += min(max(target - speed[i], -limit), limit)
        physics.set_wheel_speeds(speed[0] / WHEEL_RADIUS, speed[1] / WHEEL_RADIUS)

    def _stop(self, physics):
        # setReward publishes a zero Twist after a goal: the robot stops until the next command.
        self._rim_target[:] = 0.0
        if self.loop.wheel_acceleration == 0.0:
            physics.set_wheel_speeds(0.0, 0.0)

    def after_step(self, physics):
        if self.loop.odometry == "wheel":
            self._update_odometry(physics)
        self.goal_reached = False
        raw = physics.lidar_raw(self._raw)
        if self.loop.collision_rule == "contact_or_range":
            collided = float(raw.min()) < self.collision_range or physics.hazard_contact()
            self._read_scan(physics, raw)
        else:
            self._read_scan(physics, raw)
            collided = scan_collision(self._scan, self.collision_range)
        if collided:
            self.collided = True
            self._reward = self.collision_penalty
            self._discount = 0.0
            return
        position = physics.robot_position()
        if math.hypot(position[0] - self.goal[0], position[1] - self.goal[1]) < self.goal_radius:
            self.goals_reached += 1
            self.goal_reached = True
            self._reward = self.goal_reward
            self._respawn_goal(physics)
            self._update_goal_terms()
            if self.loop.stop_on_goal:
                self._stop(physics)
            return
        self._update_goal_terms()
        self._reward = shaping_reward(
            self._heading, self._distance, self._action, self.goal_distance
        )

    def get_observation(self, physics):
        if self._observation_stale:
            self._read_scan(physics)
            self._update_goal_terms()
        return collections.OrderedDict(
            lidar=self._scan.copy(),
            heading=np.array([self._heading]),
            distance=np.array([self._distance]),
        )

    def get_reward(self, physics):
        return self._reward

    def get_termination(self, physics):
        return self._discount

    # Internals.
    def _read_scan(self, physics, raw=None):
        scan = self._scan
        if raw is None:
            physics.lidar_raw(scan)
        else:
            np.copyto(scan, raw)
        near = None
        if self.loop.near_range == "no_hit":
            # Gazebo's rays start at the minimum range: nearer surfaces are not hit.
            near = scan < LIDAR_MIN_RANGE
        if self.lidar_noise > 0.0:
            scan += self.lidar_noise * self.random.standard_normal(NUM_BEAMS)
        np.clip(scan, LIDAR_MIN_RANGE, LIDAR_MAX_RANGE, out=scan)
        if near is not None:
            scan[near] = LIDAR_MAX_RANGE  # inf, which ROBOTIS maps to 3.5; Gazebo adds no noise
        self._observation_stale = False

    def _update_odometry(self, physics):
        # ROS diff_drive_controller odometry: wheel angle increments, exact arc integration.
        qpos = physics._qpos
        left = qpos[physics._wheel_left_qpos]
        right = qpos[physics._wheel_right_qpos]
        wheels = self._wheels
        d_left = (left - wheels[0]) * WHEEL_RADIUS
        d_right = (right - wheels[1]) * WHEEL_RADIUS
        wheels[0] = left
        wheels[1] = right
        linear = 0.5 * (d_left + d_right)
        angular = (d_right - d_left) / WHEEL_SEPARATION
        odom = self.odometry
        x, y, yaw = float(odom[0]), float(odom[1]), float(odom[2])
        if abs(angular) < 1e-6:
            direction = yaw + 0.5 * angular
            x += linear * math.cos(direction)
            y += linear * math.sin(direction)
        else:
            radius = linear / angular
            new_yaw = yaw + angular
            x += radius * (math.sin(new_yaw) - math.sin(yaw))
            y -= radius * (math.cos(new_yaw) - math.cos(yaw))
            yaw = new_yaw
        odom[0] = x
        odom[1] = y
        odom[2] = _wrap(yaw)

    def _update_goal_terms(self):
        x, y, yaw = float(self.odometry[0]), float(self.odometry[1]), float(self.odometry[2])
        dx = float(self.goal[0]) - x
        dy = float(self.goal[1]) - y
        self._heading = _wrap(math.atan2(dy, dx) - yaw)
        self._distance = math.hypot(dx, dy)
        if self.loop.odometry == "ground_truth_30hz":
            # ROBOTIS getOdometry / getState round heading and distance to 2 decimals.
            self._heading = round(self._heading, 2)
            self._distance = round(self._distance, 2)

    def _set_goal_distance(self):
        # D_g from the odometry pose, as the original; floored so 2**(D_c/D_g) stays finite.
        dx = float(self.goal[0]) - float(self.odometry[0])
        dy = float(self.goal[1]) - float(self.odometry[1])
        distance = math.hypot(dx, dy)
        if self.loop.odometry == "ground_truth_30hz":
            distance = round(distance, 2)  # ROBOTIS getGoalDistace
        self.goal_distance = max(distance, self.goal_radius, 1e-3)

    def _respawn_goal(self, physics):
        new_goal = sample_goal(self.random, self.goal)
        self.goal = np.array(new_goal, dtype=float)
        physics.set_goal_marker(*new_goal)
        # Refresh body poses so a render right now shows the marker at the new goal.
        mujoco.mj_kinematics(physics._m, physics._d)
        self._set_goal_distance()

    # Episode state, for repro.env.get_state / set_state.
    def get_task_state(self):
        """Task part of `repro.env.get_state(env)`, as plain python / numpy values."""
        name, keys, pos, has_gauss, cached = self.random.get_state()
        return {
            "stage": int(self.stage),
            "goal": self.goal.copy(),
            "goal_distance": float(self.goal_distance),
            "odometry": self.odometry.copy(),
            "wheels": self._wheels.copy(),
            "goals_reached": int(self.goals_reached),
            "collided": bool(self.collided),
            "action": int(self._action),
            "rim_target": self._rim_target.copy(),
            "rim_speed": self._rim_speed.copy(),
            "random": {
                "bit_generator": str(name),
                "keys": np.array(keys, dtype=np.uint32),
                "pos": int(pos),
                "has_gauss": int(has_gauss),
                "cached_gaussian": float(cached),
            },
        }

    def set_task_state(self, state):
        """Restores `get_task_state()` output; accepts the older dicts (with previous_goal,
        without the rim speeds, which were then always the action's own)."""
        if int(state["stage"]) != self.stage:
            raise ValueError(
                f"State is of stage {state['stage']}, this task is stage {self.stage}."
            )
        self.goal = np.array(state["goal"], dtype=float)
        self.goal_distance = float(state["goal_distance"])
        self.odometry = np.array(state["odometry"], dtype=float)
        self._wheels = np.array(state["wheels"], dtype=float)
        self.goals_reached = int(state["goals_reached"])
        self.collided = bool(state["collided"])
        self._action = int(state["action"])
        default_rim = np.array(_WHEEL_SPEEDS[self._action]) * WHEEL_RADIUS
        self._rim_target = np.array(state.get("rim_target", default_rim), dtype=float)
        self._rim_speed = np.array(state.get("rim_speed", default_rim), dtype=float)
        r = state["random"]
        self.random.set_state(
            (
                r["bit_generator"],
                np.asarray(r["keys"], dtype=np.uint32),
                int(r["pos"]),
                int(r["has_gauss"]),
                float(r["cached_gaussian"]),
            )
        )
        self._pending_start = self._pending_goal = None
        self._observation_stale = True


def shaping_reward(heading, distance, action, goal_distance):
    """ROBOTIS shaping reward in closed form (reference facts, section 1)."""
    tr = 1.0 - 2.0 * abs(_wrap(heading + (action - 2) * math.pi / 8)) / math.pi
    return round(5.0 * tr, 2) * 2.0 ** (distance / goal_distance)
