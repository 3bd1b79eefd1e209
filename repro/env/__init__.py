"""TurtleBot3 LiDAR navigation environments (dm_control, with a gymnasium adapter).

State save/restore lives in module functions: `get_state(env)` / `set_state(env, state)`.
"""

import ctypes.util
import os


def _default_gl_backend():
    # dm_control fails at import when MUJOCO_GL names a missing library, so fall back to
    # OSMesa, then to no renderer (rendering then raises, everything else works).
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            return backend
    return "disable"


# Headless rendering: must be chosen before dm_control (and its GL bindings) is imported.
if "MUJOCO_GL" not in os.environ:
    os.environ["MUJOCO_GL"] = _default_gl_backend()

import gymnasium  # noqa: E402
import numpy as np  # noqa: E402

from repro.env.navigation import (  # noqa: E402
    ANGULAR_VELOCITIES,
    CONTROL_TIMESTEP,
    DEFAULT_TASK_OPTIONS,
    DEFAULT_TIME_LIMIT,
    FIRST_GOAL,
    LIDAR_MAX_RANGE,
    LIDAR_MIN_RANGE,
    LINEAR_VELOCITY,
    NUM_ACTIONS,
    NUM_BEAMS,
    OBS_DIM,
    PHYSICS_TIMESTEP,
    STAGES,
    START_POSE,
    WHEEL_RADIUS,
    WHEEL_SEPARATION,
    Navigation,
    Physics,
    get_model_xml,
    get_state,
    load,
    reset_to,
    sample_goal,
    set_state,
    shaping_reward,
)

__all__ = [
    "ANGULAR_VELOCITIES",
    "CONTROL_TIMESTEP",
    "DEFAULT_TASK_OPTIONS",
    "DEFAULT_TIME_LIMIT",
    "FIRST_GOAL",
    "LIDAR_MAX_RANGE",
    "LIDAR_MIN_RANGE",
    "LINEAR_VELOCITY",
    "NUM_ACTIONS",
    "NUM_BEAMS",
    "OBS_DIM",
    "PHYSICS_TIMESTEP",
    "STAGES",
    "START_POSE",
    "WHEEL_RADIUS",
    "WHEEL_SEPARATION",
    "FlatObservation",
    "Navigation",
    "Physics",
    "flatten_observation",
    "get_model_xml",
    "get_state",
    "load",
    "make_gym",
    "reset_to",
    "sample_goal",
    "set_state",
    "shaping_reward",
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
    """

    def __init__(self, env, dm_env):
        super().__init__(env)
        self.dm_env = dm_env
        low = np.array([LIDAR_MIN_RANGE] * NUM_BEAMS + [-np.pi, 0.0], dtype=np.float32)
        high = np.array([LIDAR_MAX_RANGE] * NUM_BEAMS + [np.pi, np.inf], dtype=np.float32)
        self.observation_space = gymnasium.spaces.Box(low, high, dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.dm_env.task.restart()
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        if truncated and self.dm_env.task.collided:
            # dm_control reports discount 1 at the step limit even for a collision there
            terminated, truncated = True, False
        return obs, reward, terminated, truncated, info

    def observation(self, observation):
        return flatten_observation(observation)


def make_gym(
    stage=1, seed=None, time_limit=DEFAULT_TIME_LIMIT, *, render_mode=None, **task_options
):
    """Gymnasium view of `load(...)`: Discrete(5) actions, Box(26,) float32 observations.

    Collision -> terminated (discount 0), time limit -> truncated (via shimmy).
    `render_mode` ("rgb_array" or None) is passed to shimmy's DmControlCompatibilityV0.
    """
    from shimmy.dm_control_compatibility import DmControlCompatibilityV0

    dm_env = load(stage=stage, seed=seed, time_limit=time_limit, **task_options)
    env = DmControlCompatibilityV0(
        dm_env,
        render_mode=render_mode,
        render_kwargs={"camera_id": "top", "width": 240, "height": 240},
    )
    return FlatObservation(env, dm_env)
