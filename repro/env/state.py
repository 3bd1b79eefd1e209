"""Episode control and exact save/restore of a `NavigationEnvironment` (see navigation.py).

The state dict is plain data (numpy arrays, python scalars/strings, nested dicts): storable
without pickle. "version" stays 1: later fields were only added, and `set_state` accepts the
older dicts (with the task's "previous_goal", without "ticks" or the rim speeds).
"""

import mujoco
import numpy as np

from repro.schema import FIRST_GOAL, START_POSE

_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
STATE_VERSION = 1


def reset_to(env, start=START_POSE, goal=FIRST_GOAL):
    """Starts a new episode of `env` at `start` = (x, y, yaw) with goal (x, y).

    The task's random state is not used to choose the goal (it is still used for LiDAR
    noise). Later plain resets keep this goal until one is reached, like any goal.
    """
    env.task.set_next_episode(start=start, goal=goal)
    return env.reset()


def get_state(env):
    """Everything needed to continue `env`'s episode bit-for-bit, as a plain dict.

    Holds MuJoCo's full integration state (qpos, qvel, ctrl, warm start, mocap goal marker,
    time), the task state (goal, D_g, odometry, counters, the rim-speed controller, the
    RandomState state) and the environment's step and tick counters and reset flag.
    """
    physics = env.physics
    m, d = physics.model.ptr, physics.data.ptr
    buf = np.empty(mujoco.mj_stateSize(m, _STATE_SPEC))
    mujoco.mj_getState(m, d, buf, _STATE_SPEC)
    return {
        "version": STATE_VERSION,
        "physics": buf,
        "task": env.task.get_task_state(),
        "environment": {
            "step_count": int(env.step_count),
            "ticks": int(env.ticks),
            "reset_next_step": bool(env.reset_next_step),
        },
    }


def set_state(env, state):
    """Restores `get_state` output into `env` (e.g. a fresh one from `load` of that stage)."""
    if int(state.get("version", STATE_VERSION)) != STATE_VERSION:
        raise ValueError(f"Unknown env state version {state['version']!r}.")
    physics = env.physics
    m, d = physics.model.ptr, physics.data.ptr
    buf = np.asarray(state["physics"], dtype=np.float64)
    if buf.shape != (mujoco.mj_stateSize(m, _STATE_SPEC),):
        raise ValueError("Physics state size does not match this model (another stage?).")
    env.task.set_task_state(state["task"])
    mujoco.mj_setState(m, d, buf, _STATE_SPEC)
    # Recompute positions, contacts and sensors, as the last step's mj_step1 had done.
    physics.forward()
    counters = state["environment"]
    step_count = int(counters["step_count"])
    # Before "ticks" was stored every step spanned one tick.
    env.restore_counters(
        step_count, int(counters.get("ticks", step_count)), counters["reset_next_step"]
    )
