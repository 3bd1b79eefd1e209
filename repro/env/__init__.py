"""TurtleBot3 LiDAR navigation environments (dm_control, with a gymnasium adapter).

Modules: `navigation` (physics, task, `NavigationEnvironment`, `load` and the named stage
constructors), `state` (`reset_to`, `get_state`, `set_state`); profile defaults live in
`repro.schema.ENV_PROFILES` (MuJoCo-free, shared with `repro.config.TaskConfig`).
"""

import ctypes.util
import os
import sys


def _default_gl_backend():
    # dm_control fails at import when MUJOCO_GL names a missing library, so fall back to
    # OSMesa, then to no renderer (rendering then raises, everything else works).
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            return backend
    return "disable"


def has_display() -> bool:
    """Whether a window can open (a human render mode, the interactive viewer)."""
    if sys.platform.startswith("linux") or "bsd" in sys.platform:
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


# Headless rendering: must be chosen before dm_control (and its GL bindings) is imported.
if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = _default_gl_backend()

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

from repro.env.navigation import (  # noqa: E402
    ANGULAR_VELOCITIES,
    ARENA_HALF_WIDTH,
    BEAM_ANGLES,
    CONTROL_TIMESTEP,
    DEFAULT_TASK_OPTIONS,
    DEFAULT_TIME_LIMIT,
    FIRST_GOAL,
    LIDAR_MAX_RANGE,
    LIDAR_MIN_RANGE,
    LINEAR_VELOCITY,
    MAX_GOAL_DISTANCE,
    NUM_ACTIONS,
    NUM_BEAMS,
    OBS_DIM,
    PHYSICS_TIMESTEP,
    PROFILE_OPTIONS,
    STAGES,
    START_POSE,
    WHEEL_RADIUS,
    WHEEL_SEPARATION,
    Navigation,
    NavigationEnvironment,
    Physics,
    get_model_xml,
    load,
    moving_obstacles,
    sample_goal,
    sample_start_pose,
    scan_collision,
    shaping_reward,
    static_obstacles,
    walls,
)
from repro.env.state import get_state, reset_to, set_state  # noqa: E402
from repro.schema import ENV_PROFILES  # noqa: E402

__all__ = [
    "ANGULAR_VELOCITIES",
    "ARENA_HALF_WIDTH",
    "BEAM_ANGLES",
    "CONTROL_TIMESTEP",
    "DEFAULT_TASK_OPTIONS",
    "DEFAULT_TIME_LIMIT",
    "ENV_PROFILES",
    "FIRST_GOAL",
    "GYM_IDS",
    "LIDAR_MAX_RANGE",
    "LIDAR_MIN_RANGE",
    "LINEAR_VELOCITY",
    "MAX_GOAL_DISTANCE",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "OBS_DIM",
    "PHYSICS_TIMESTEP",
    "PROFILE_OPTIONS",
    "STAGES",
    "START_POSE",
    "WHEEL_RADIUS",
    "WHEEL_SEPARATION",
    "FlatObservation",
    "Navigation",
    "NavigationEnvironment",
    "Physics",
    "flatten_observation",
    "get_model_xml",
    "get_state",
    "has_display",
    "load",
    "make_gym",
    "moving_obstacles",
    "reset_to",
    "sample_goal",
    "sample_start_pose",
    "scan_collision",
    "set_state",
    "shaping_reward",
    "static_obstacles",
    "walls",
]


def flatten_observation(obs):
    """OrderedDict observation -> float32 (26,): lidar[0..23], heading, distance."""
    out = np.empty(OBS_DIM, dtype=np.float32)
    out[:NUM_BEAMS] = obs["lidar"]
    out[NUM_BEAMS : NUM_BEAMS + 1] = obs["heading"]
    out[NUM_BEAMS + 1 :] = obs["distance"]
    return out


class FlatObservation(gymnasium.ObservationWrapper):
    """Flattens the dict observation to Box(26,) float32; a seeded reset forgets goals.

    `reset(seed=...)` restarts the goal history (first goal (0.6, 0)) so that a seed alone
    determines the episode, as gymnasium expects. `dm_env` gives the wrapped dm_control env.
    `info` has `is_success` (a goal reached this step), `goals_reached` and `collided`
    (this episode).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / CONTROL_TIMESTEP)}

    def __init__(self, env, dm_env):
        super().__init__(env)
        self.dm_env = dm_env
        # shimmy advertises every dm_control render mode and render_fps from the control
        # timestep in ms (200); what works here is rgb_array, at the LiDAR's 5 Hz.
        self.metadata = {**env.metadata, **FlatObservation.metadata}
        low = np.array([LIDAR_MIN_RANGE] * NUM_BEAMS + [-np.pi, 0.0], dtype=np.float32)
        high = np.array(
            [LIDAR_MAX_RANGE] * NUM_BEAMS + [np.pi, MAX_GOAL_DISTANCE], dtype=np.float32
        )
        self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.dm_env.task.restart()
        obs, info = super().reset(seed=seed, options=options)
        return obs, {**info, **self._task_info()}

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {**info, **self._task_info()}

    def _task_info(self):
        task = self.dm_env.task
        return {
            "is_success": bool(task.goal_reached),
            "goals_reached": int(task.goals_reached),
            "collided": bool(task.collided),
        }

    def observation(self, observation):
        return flatten_observation(observation)


def make_gym(
    stage=1,
    seed=None,
    time_limit=DEFAULT_TIME_LIMIT,
    *,
    profile="ideal",
    render_mode=None,
    **options,
):
    """Gymnasium view of `load(...)`: Discrete(5) actions, Box(26,) float32 observations.

    Collision -> terminated (discount 0), time limit -> truncated (via shimmy). `profile`
    and `options` are those of `load`. `render_mode` ("rgb_array" or None) is passed to
    shimmy's DmControlCompatibilityV0.
    """
    from shimmy.dm_control_compatibility import DmControlCompatibilityV0

    if render_mode == "human" and not has_display():
        # shimmy opens a glfw window on the first step, which aborts the interpreter without
        # a display (rc 134): refuse it here, with what to do instead.
        raise ValueError(
            "render_mode='human' needs a display (neither DISPLAY nor WAYLAND_DISPLAY is "
            "set); use render_mode='rgb_array', or `python -m repro record` for a video"
        )
    dm_env = load(stage=stage, seed=seed, time_limit=time_limit, profile=profile, **options)
    env = DmControlCompatibilityV0(
        dm_env,
        render_mode=render_mode,
        render_kwargs={"camera_id": "top", "width": 240, "height": 240},
    )
    return FlatObservation(env, dm_env)


from repro import GYM_IDS  # noqa: E402 (registered by `import repro`, which this implies)
