"""The evaluation protocol behind Table IV.

- Cases: ``eval_episodes`` fixed cases. The robot starts at the reset pose (origin, yaw 0,
  as the original); goal i is the i-th draw of the stage's own goal sampler
  (``repro.env.sample_goal``, previous-goal rule included, the first draw following the
  original's first goal (0.6, 0)) from ``RunConfig.eval_seed``, a seed disjoint from
  training seeds. Every method and seed sees the same cases.
- Policy: greedy (epsilon 0) with the method's own skip rule: a new argmax action when
  t mod action_skip == 0, else the previous action; dropout off.
- An episode ends at the first goal (success), a collision, or the time limit (50 s).
- Success rate = successes / cases; time to goal = mean simulated time of the successful
  cases (steps x 0.2 s).
- Each evaluation uses a fresh evaluation env seeded with ``eval_seed``, so LiDAR noise, if
  on, is a fixed function of the case sequence and the policy.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import torch

from repro import env as nav
from repro.agents.networks import StackedQNetwork
from repro.agents.replay import ReplayMemory
from repro.config import AgentConfig, TaskConfig

EVAL_COLUMNS = [
    "case",
    "goal_x",
    "goal_y",
    "goal_distance_m",
    "success",
    "collided",
    "time_to_goal_s",
    "steps",
]
PATH_COLUMNS = ["case", "step", "x", "y"]
START_POSE = (0.0, 0.0, 0.0)
FIRST_GOAL = (0.6, 0.0)


def make_cases(task: TaskConfig, n: int, seed: int) -> np.ndarray:
    """(n, 2) goals: consecutive draws of the stage's goal sampler from ``seed``."""
    random_state = np.random.RandomState(seed)
    goals, previous = [], FIRST_GOAL
    for _ in range(n):
        previous = tuple(float(v) for v in nav.sample_goal(random_state, previous, task.stage))
        goals.append(previous)
    return np.asarray(goals, dtype=np.float64)


@torch.no_grad()
def evaluate(
    net: StackedQNetwork, agent: AgentConfig, task: TaskConfig, cases: np.ndarray, seed: int
) -> list[tuple[pd.DataFrame, pd.DataFrame]]:
    """Run every case with each of ``net``'s models; per model (results, paths) frames."""
    n_models = net.num_models
    device = next(net.parameters()).device
    envs = [
        nav.load(task.stage, seed=seed, time_limit=task.time_limit, **task.env_options())
        for _ in range(n_models)
    ]
    max_steps = int(round(task.time_limit / nav.CONTROL_TIMESTEP))
    results = [[] for _ in range(n_models)]
    paths = [[] for _ in range(n_models)]
    for case, goal in enumerate(cases):
        windows = [ReplayMemory(max_steps + 2, nav.OBS_DIM, agent.history) for _ in range(n_models)]
        steps = np.zeros(n_models, dtype=np.int64)
        prev = np.zeros(n_models, dtype=np.int64)
        outcome = [None] * n_models
        for k, env in enumerate(envs):
            ts = nav.reset_to(env, start=START_POSE, goal=tuple(goal))
            windows[k].start_episode(nav.flatten_observation(ts.observation))
            x, y = env.physics.robot_position()
            paths[k].append((case, 0, float(x), float(y)))
        while any(o is None for o in outcome):
            batch = np.stack([w.latest_window() for w in windows])[:, None]
            greedy = net(torch.from_numpy(batch).to(device))[:, 0].argmax(dim=1).cpu().numpy()
            for k, env in enumerate(envs):
                if outcome[k] is not None:
                    continue
                a = greedy[k] if steps[k] % agent.action_skip == 0 else prev[k]
                ts = env.step(int(a))
                prev[k] = a
                steps[k] += 1
                windows[k].add(int(a), 0.0, False, nav.flatten_observation(ts.observation))
                x, y = env.physics.robot_position()
                paths[k].append((case, int(steps[k]), float(x), float(y)))
                if env.task.goals_reached > 0:
                    outcome[k] = "success"
                elif ts.last():
                    outcome[k] = "collision" if env.task.collided else "timeout"
        dist = float(np.hypot(*goal))
        for k in range(n_models):
            ok = outcome[k] == "success"
            t = steps[k] * nav.CONTROL_TIMESTEP if ok else np.nan
            results[k].append(
                (
                    case,
                    goal[0],
                    goal[1],
                    dist,
                    int(ok),
                    int(outcome[k] == "collision"),
                    t,
                    int(steps[k]),
                )
            )
    return [
        (pd.DataFrame(r, columns=EVAL_COLUMNS), pd.DataFrame(p, columns=PATH_COLUMNS))
        for r, p in zip(results, paths, strict=True)
    ]


def summarize(results: pd.DataFrame) -> dict:
    """Success rate and mean time to goal of one evaluation (the Table IV numbers)."""
    ok = results["success"] == 1
    return {
        "success_rate": float(ok.mean()),
        "time_to_goal_s": float(results.loc[ok, "time_to_goal_s"].mean())
        if ok.any()
        else float("nan"),
        "collision_rate": float(results["collided"].mean()),
    }
