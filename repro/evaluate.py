"""The evaluation protocol behind Table IV.

- Cases: ``eval_episodes`` fixed cases. The robot starts at the reset pose (origin, yaw 0,
  as the original); goal i is the i-th draw of the stage's own goal sampler
  (``repro.env.sample_goal``, previous-goal rule included, the first draw following the
  original's first goal (0.6, 0)) from ``RunConfig.eval_seed``, a seed disjoint from
  training seeds. Every method and seed sees the same cases.
- Policy: greedy (epsilon 0) with the method's own skip rule: a new argmax action when
  t mod action_skip == 0, else the previous action; dropout off (``GreedyPolicy``). The
  skip at evaluation can be chosen instead (``evaluate_model(..., action_skip=1)``: greedy
  at every step; ``repro evaluate --eval-skip``). Any other ``Policy`` (e.g. the
  ``HeadingRule`` reference) is evaluated the same way.
- An episode ends at the first goal (success), a collision, or the time limit (50 s).
- Success rate = successes / cases; time to goal = mean simulated time of the successful
  cases (simulated seconds: steps x 0.2 s, latency included under the ROS-Gazebo profile).
- Each evaluation uses a fresh evaluation env seeded with ``eval_seed``, so LiDAR noise, if
  on, is a fixed function of the case sequence and the policy.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from repro import env as nav
from repro import lifecycle, schema
from repro.agents.networks import StackedQNetwork
from repro.agents.policy import ClearanceRule, GreedyPolicy, HeadingRule, Policy
from repro.config import RunConfig, TaskConfig
from repro.schema import REFERENCE_POLICIES


def make_cases(n: int, seed: int) -> np.ndarray:
    """(n, 2) goals: consecutive draws of the goal sampler from ``seed`` (the same in every
    task: the ROBOTIS respawn rule does not depend on the stage)."""
    random_state = np.random.RandomState(seed)
    goals, previous = [], schema.FIRST_GOAL
    for _ in range(n):
        previous = tuple(float(v) for v in nav.sample_goal(random_state, previous))
        goals.append(previous)
    return np.asarray(goals, dtype=np.float64)


START_STREAM = 1  # SeedSequence stream of the random start poses (the goals use the seed itself)


def make_starts(task: TaskConfig, cases: np.ndarray, seed: int) -> np.ndarray:
    """(n, 3) random start poses (x, y, yaw), one per case's goal, from ``seed``'s own stream:
    uniform positions at least 0.3 m from the walls, the goal and the obstacles, uniform yaw
    (``repro.env.sample_start_pose``). The goals stay those of ``make_cases``."""
    state = np.random.SeedSequence([seed, START_STREAM]).generate_state(1)[0]
    random_state = np.random.RandomState(int(state))
    return np.asarray(
        [nav.sample_start_pose(random_state, tuple(g), task.stage) for g in cases], dtype=float
    )


def evaluate(
    policy: Policy,
    task: TaskConfig,
    cases: np.ndarray,
    seed: int,
    starts: np.ndarray | None = None,
    env=None,
    on_step=None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Run every case with ``policy``: (results, paths) frames (EVAL_COLUMNS, PATH_COLUMNS).

    Case i starts at ``starts[i]`` (default: the reset pose); ``goal_distance_m`` is measured
    from the start. ``env`` must be a fresh env of ``make_env(task, seed)`` (default: one is
    made). ``on_step(env, case, step, action, timestep, outcome)``, if given, is called after
    every reset (step 0, action None) and step; outcome is None until the case's last step,
    then "success", "collision" or "timeout" (``repro record`` draws its frames there).
    """
    env = make_env(task, seed) if env is None else env
    results, paths = [], []
    for case, goal in enumerate(cases):
        # A stop signal deferred by the caller (training) ends the evaluation between cases.
        lifecycle.check(lambda case=case: f"evaluation case {case + 1} of {len(cases)}")
        start = schema.START_POSE if starts is None else tuple(float(v) for v in starts[case])
        ts = nav.reset_to(env, start=start, goal=tuple(goal))
        action = policy.reset(nav.flatten_observation(ts.observation))
        steps = 0
        x, y = env.physics.robot_position()
        paths.append((case, 0, float(x), float(y)))
        if on_step is not None:
            on_step(env, case, 0, None, ts, None)
        while True:
            ts = env.step(action)
            steps += 1
            x, y = env.physics.robot_position()
            paths.append((case, steps, float(x), float(y)))
            outcome = None
            if env.task.goals_reached > 0:
                outcome = "success"
            elif ts.last():
                outcome = "collision" if env.task.collided else "timeout"
            if on_step is not None:
                on_step(env, case, steps, action, ts, outcome)
            if outcome is not None:
                break
            action = policy(nav.flatten_observation(ts.observation))
        ok = outcome == "success"
        results.append(
            {
                "case": case,
                "goal_x": goal[0],
                "goal_y": goal[1],
                "goal_distance_m": float(np.hypot(goal[0] - start[0], goal[1] - start[1])),
                "success": int(ok),
                "collided": int(outcome == "collision"),
                "time_to_goal_s": env.elapsed_time() if ok else np.nan,
                "steps": steps,
            }
        )
    return (
        pd.DataFrame(results, columns=list(schema.EVAL_COLUMNS)),
        pd.DataFrame(paths, columns=list(schema.PATH_COLUMNS)),
    )


def reference_policy(name: str, task: TaskConfig, action_skip: int = 1) -> Policy:
    """The reference policy ``name`` for ``task`` (the clearance rule reads its beam layout)."""
    if name == "heading_rule":
        return HeadingRule(action_skip)
    if name == "clearance_rule":
        layout = task.profile_options().beam_layout
        return ClearanceRule(nav.BEAM_ANGLES[layout], action_skip)
    raise ValueError(f"unknown reference policy {name!r}; choose from {REFERENCE_POLICIES}")


def make_env(task: TaskConfig, seed: int):
    """The evaluation env: one per evaluation, seeded with the evaluation seed, so that LiDAR
    noise is a fixed function of the cases and the policy."""
    return nav.load(task.stage, seed=seed, time_limit=task.time_limit, **task.env_options())


def evaluate_model(
    net: StackedQNetwork, config: RunConfig, cases: np.ndarray, action_skip: int | None = None
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The Table IV evaluation of a one-model network trained with ``config``, holding each
    decision ``action_skip`` steps (None: the method's own skip, as training did)."""
    skip = config.agent.action_skip if action_skip is None else action_skip
    policy = GreedyPolicy(net, config.agent.history, skip)
    return evaluate(policy, config.task, cases, config.eval_seed)
