"""Pins the default ("ideal") task bit for bit to the code the committed results came from.

The hashes were recorded with the env of commit 895ce04, before the ROS-Gazebo profile was
added. A rollout covers goals, collisions, timeouts and auto-resets; it hashes every
observation, reward, discount, step type, true robot pose, the final MuJoCo state and the
task RNG state. MuJoCo is deterministic on one build and CPU; a different machine may give
other last bits (then re-record on the reference code, never on changed code).
"""

import hashlib

import numpy as np
import pytest

import repro.env as E

# Recorded with the code of commit 895ce04 (see the module docstring).
# key: (stage, time_limit) -> (sha256, event counts of the 300 steps)
EXPECTED = {
    (1, 50.0): (
        "f3e8f303bf533ecf4889a96f7ae15b6ec356a9acb0c04cc8618b8a8a4ad0d436",
        {"goals": 1, "collisions": 3, "timeouts": 0, "resets": 3},
    ),
    (2, 50.0): (
        "9e5f4a41e00606bf52f53c39d2b9261dee54a565b10ad6575b36643596a18bc4",
        {"goals": 1, "collisions": 4, "timeouts": 0, "resets": 4},
    ),
    (3, 50.0): (
        "c60d0287e985845a8b905d88142eb237dc21fce5bebac07e6a49d50e16d3030a",
        {"goals": 1, "collisions": 11, "timeouts": 0, "resets": 11},
    ),
    (1, 10.0): (
        "8b14992bf563d460393f24f1aee24cdc3a43aae290033660a9a261b9149f39c6",
        {"goals": 1, "collisions": 0, "timeouts": 5, "resets": 5},
    ),
}


def _actions(n=300):
    # Straight to the first goal (0.6, 0) and on into the wall, then random actions.
    rng = np.random.RandomState(5)
    return [2] * 60 + [int(a) for a in rng.randint(5, size=n - 60)]


def rollout_digest(stage, time_limit, n=300, **kw):
    env = E.load(stage=stage, seed=123, time_limit=time_limit, **kw)
    h = hashlib.sha256()
    ts = env.reset()
    h.update(E.flatten_observation(ts.observation).astype(np.float64).tobytes())
    counts = {"goals": 0, "collisions": 0, "timeouts": 0, "resets": 0}
    for a in _actions(n):
        ts = env.step(a)
        h.update(np.asarray(ts.observation["lidar"], np.float64).tobytes())
        h.update(np.asarray(ts.observation["heading"], np.float64).tobytes())
        h.update(np.asarray(ts.observation["distance"], np.float64).tobytes())
        h.update(repr((ts.reward, ts.discount, int(ts.step_type))).encode())
        h.update(env.physics.robot_position().tobytes())
        h.update(np.float64(env.physics.robot_yaw()).tobytes())
        if ts.first():
            counts["resets"] += 1
        elif ts.reward == 200.0:
            counts["goals"] += 1
        if ts.last():
            counts["collisions" if ts.discount == 0.0 else "timeouts"] += 1
    state = E.get_state(env)
    h.update(np.asarray(state["physics"]).tobytes())
    r = state["task"]["random"]
    h.update(np.asarray(r["keys"]).tobytes())
    h.update(repr((r["pos"], r["has_gauss"], r["cached_gaussian"])).encode())
    return h.hexdigest(), counts


@pytest.mark.parametrize("key", sorted(EXPECTED))
def test_ideal_rollout_is_bit_identical(key):
    digest, counts = rollout_digest(*key)
    expected_digest, expected_counts = EXPECTED[key]
    assert counts == expected_counts
    assert digest == expected_digest


if __name__ == "__main__":
    for key in sorted(EXPECTED):
        print(key, *rollout_digest(*key))
