"""Facts shared by the env, training, evaluation and the report: one place for each.

Imports neither torch nor MuJoCo, so the report (which reads CSV only) and the smoke checks
use the same names and numbers as the code that writes the files.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, fields, replace

import numpy as np

# -- the task ---------------------------------------------------------------------------------
CONTROL_TIMESTEP = 0.2
"""Seconds of simulated time per control step: one 5 Hz LiDAR frame. [ROBOTIS]"""
ARENA_HALF_WIDTH = 1.85
"""Free space inside the walls is [-1.85, 1.85]^2 (m). [ROBOTIS stage 1 world]"""
TIME_LIMIT = 50.0
"""Episode time limit in simulated seconds: 50 s = 250 control steps. [paper]"""
MAX_TIME_LIMIT = 3600.0
"""The longest time limit a run's task may have (18,000 steps; 72 times the paper's): a
longer one cannot be meant, and an evaluation case under it could run for hours."""


def time_limit_problem(value) -> str | None:
    """Why ``value`` is no episode time limit (a finite number of simulated seconds of at
    least one control step), or None. A NaN never truncates, a negative one at once."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f"time_limit must be a number of seconds, got {value!r}"
    if not (CONTROL_TIMESTEP <= float(value) < float("inf")):
        return (
            f"time_limit must be finite and >= one control step ({CONTROL_TIMESTEP} s), "
            f"got {value!r}"
        )
    return None


TASK_DEFAULTS = {
    # Gaussian range noise (m) of the Gazebo LDS-01 model the paper trained with.
    "lidar_noise": 0.01,
    # The paper's text; the ROBOTIS code used -200.
    "collision_penalty": -100.0,
    "goal_reward": 200.0,
    # Goal reached when the true distance is below this (m).
    "goal_radius": 0.20,
    # Collision when the smallest beam is below this (m); see the collision_rule option.
    "collision_range": 0.13,
}
"""The env's task options and their defaults (``repro.env.load`` keywords; ``TaskConfig``
takes its defaults from here)."""
OBSTACLE_POSITIONS = ((0.6, 0.6), (0.6, -0.6), (-0.6, 0.6), (-0.6, -0.6))
"""Where the cylinders of stages 2 and 3 stand at an episode's start (m). [ROBOTIS]"""
OBSTACLE_RADIUS = 0.15
"""The cylinders' radius (m). [ROBOTIS]"""
START_POSE = (0.0, 0.0, 0.0)
"""Reset pose (x, y, yaw) of every episode, as the original."""
FIRST_GOAL = (0.6, 0.0)
"""The first goal of the ROBOTIS respawn sequence (m)."""

# -- the methods ------------------------------------------------------------------------------
NETWORKS = ("mlp", "gru")
"""The network kinds a method may name (``AgentConfig.network``); each is implemented once,
in ``repro.agents.networks.ARCHITECTURES`` (tested to hold exactly these)."""
METHOD_FIELDS = {
    # the paper's three methods, in the order its tables list them
    "dqn": {"network": "mlp", "history": 1, "action_skip": 1},
    "dqn_gru": {"network": "gru", "history": 4, "action_skip": 1},
    "dqn_gru_skip": {"network": "gru", "history": 4, "action_skip": 10},
    # the ablations (not in the paper), each changing one thing of a parent method
    # (ABLATION_PARENTS) to say where an effect comes from
    "dqn_nodrop": {"network": "mlp", "history": 1, "action_skip": 1, "dropout": 0.0},
    "dqn_stack": {"network": "mlp", "history": 4, "action_skip": 1, "dropout": 0.0},
    "dqn_skip": {"network": "mlp", "history": 1, "action_skip": 10},
}
"""Every method: the ``repro.config.AgentConfig`` fields it sets (the rest are defaults).
A new method that combines existing fields is one entry here (and a label below)."""
PAPER_METHODS = ("dqn", "dqn_gru", "dqn_gru_skip")
"""The paper's three methods, in the order its tables list them (``make reproduce``)."""
ABLATION_METHODS = tuple(m for m in METHOD_FIELDS if m not in PAPER_METHODS)
"""Ablations, not in the paper (``make ablations``): each isolates one change."""
ABLATION_PARENTS = {
    "dqn_nodrop": ("dqn", {"dropout"}),  # dropout alone: dqn without its ROBOTIS dropout
    "dqn_stack": ("dqn_nodrop", {"history"}),  # history without recurrence: 4 stacked (104)
    "dqn_skip": ("dqn", {"action_skip"}),  # skipping without the GRU
}
"""Each ablation's parent method and the fields it changes (a test checks exactly these)."""
METHOD_LABELS = {
    "dqn": "DQN alone",
    "dqn_gru": "DQN + GRU",
    "dqn_gru_skip": "DQN + GRU + action skipping (proposed)",
    "dqn_nodrop": "DQN without dropout (ablation)",
    "dqn_stack": "DQN on 4 stacked observations (ablation)",
    "dqn_skip": "DQN + action skipping (ablation)",
    "heading_rule": "heading rule (not learned)",
    "heading_rule_skip10": "heading rule, skip 10 (not learned)",
    "clearance_rule": "clearance rule (not learned, uses the LiDAR)",
    "clearance_rule_skip10": "clearance rule, skip 10 (not learned)",
}
"""How tables and figures name each method; unknown methods are shown by their key."""
FIGURE_PANEL_ORDER = ("dqn", "dqn_gru_skip", "dqn_gru")
"""Fig. 6 / Fig. 7 panels (a), (b), (c), as in the paper."""
REFERENCE_POLICIES = ("heading_rule", "clearance_rule")
"""Policies that are not learned (``repro.evaluate.reference_policy``): the heading rule
ignores the LiDAR; the clearance rule is the heading rule with a LiDAR check that turns away
from an obstacle in the path."""
REFERENCE_RULES = {
    "heading_rule": ("heading_rule", 1),
    "heading_rule_skip10": ("heading_rule", 10),
    "clearance_rule": ("clearance_rule", 1),
    "clearance_rule_skip10": ("clearance_rule", 10),
}
"""The reference policies as the reports name them: name -> (policy, action skip). Each is
evaluated wherever a grid is (the conditions sweep, each regime's own task)."""


def method_sort_key(method: str) -> tuple[int, str]:
    """Paper methods first, in the paper's order, then the ablations; others alphabetically."""
    known = PAPER_METHODS + ABLATION_METHODS
    if method in known:
        return (known.index(method), "")
    return (len(known), method)


def method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


# -- the files of a run -----------------------------------------------------------------------
EPISODE_COLUMNS = (
    "episode",
    "env_steps",
    "sim_time_s",
    "total_reward",
    "mean_max_q",
    "goals_reached",
    "collided",
    "epsilon",
    "mean_loss",
)
"""``episodes.csv``: one row per training episode (Fig. 6 and Fig. 7 data)."""
TIMING_COLUMNS = ("episode", "wall_s")
"""``timing.csv``: cumulative wall-clock seconds (kept apart: not deterministic)."""
EVAL_COLUMNS = (
    "case",
    "goal_x",
    "goal_y",
    "goal_distance_m",
    "success",
    "collided",
    "time_to_goal_s",
    "steps",
)
"""``eval_<n>.csv``: one row per evaluation case (Table IV)."""
PATH_COLUMNS = ("case", "step", "x", "y")
"""``paths_<n>.csv``: the true robot position at every step of every evaluation case."""


def summarize_evaluation(results) -> dict:
    """The Table IV numbers of one evaluation (a frame of ``EVAL_COLUMNS``): cases,
    successes, success_rate, time_to_goal_s (the mean over successful cases; NaN when none
    succeeded), collision_rate and timeout_rate (neither success nor collision). The one
    summary: the CLI, the report and the conditions sweep all read it."""
    success = results["success"].to_numpy(dtype=float) == 1
    collided = results["collided"].to_numpy(dtype=float) == 1
    times = results["time_to_goal_s"].to_numpy(dtype=float)[success]
    times = times[np.isfinite(times)]
    cases = len(success)
    nan = float("nan")
    return {
        "cases": cases,
        "successes": int(success.sum()),
        "success_rate": float(success.sum() / cases) if cases else nan,
        "time_to_goal_s": float(times.mean()) if times.size else nan,
        "collision_rate": float(collided.mean()) if cases else nan,
        "timeout_rate": float((~success & ~collided).mean()) if cases else nan,
    }


# -- env profiles -----------------------------------------------------------------------------
# Pure data and validation, so that TaskConfig can check them without importing MuJoCo.
_ENV_CHOICES = {
    "beam_layout": ("uniform", "gazebo"),
    "near_range": ("clip", "no_hit"),
    "collision_rule": ("contact_or_range", "scan"),
    "odometry": ("wheel", "ground_truth_30hz"),
}
_ENV_TIMES = ("compute_latency", "latency_jitter", "wheel_acceleration")


@dataclass(frozen=True)
class LoopOptions:
    """The ROS-Gazebo loop elements, each its own env option, resolved (what the physics
    runs). The defaults are the ideal task's. What each means, with its source: the
    ``repro.config.TaskConfig`` field of the same name (and README_ENV.md).

    Raises ValueError (one line) on an unknown value, a negative time or acceleration, or
    ``latency_jitter > compute_latency``.
    """

    compute_latency: float = 0.0
    latency_jitter: float = 0.0
    beam_layout: str = "uniform"
    near_range: str = "clip"
    collision_rule: str = "contact_or_range"
    wheel_acceleration: float = 0.0
    odometry: str = "wheel"
    stop_on_goal: bool = False

    def __post_init__(self):
        for key in _ENV_TIMES:
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or value != value:
                raise ValueError(f"{key} must be a real number, got {value!r}.")
            if not (0.0 <= value < float("inf")):
                raise ValueError(f"{key} must be finite and >= 0, got {value!r}.")
            object.__setattr__(self, key, float(value))
        if self.latency_jitter > self.compute_latency:
            raise ValueError(
                f"latency_jitter ({self.latency_jitter!r}) must not exceed compute_latency "
                f"({self.compute_latency!r}): the latency must stay >= 0."
            )
        for key, allowed in _ENV_CHOICES.items():
            if getattr(self, key) not in allowed:
                raise ValueError(
                    f"Unknown {key} {getattr(self, key)!r}; allowed values are {allowed}."
                )
        if not isinstance(self.stop_on_goal, bool):
            raise ValueError(f"stop_on_goal must be True or False, got {self.stop_on_goal!r}.")

    @property
    def synchronous(self) -> bool:
        """True where nothing needs substeps: the exact ideal step, one physics call per tick."""
        return (
            self.compute_latency == 0.0
            and self.latency_jitter == 0.0
            and self.wheel_acceleration == 0.0
            and self.odometry == "wheel"
        )


ENV_PROFILE_OPTIONS = tuple(f.name for f in fields(LoopOptions))
"""The names of the loop elements (README_ENV.md has the sources)."""
ENV_PROFILES = {
    "ideal": LoopOptions(),
    "ros_gazebo": LoopOptions(
        compute_latency=0.15,
        latency_jitter=0.05,
        beam_layout="gazebo",
        near_range="no_hit",
        collision_rule="scan",
        wheel_acceleration=1.0,
        odometry="ground_truth_30hz",
        stop_on_goal=True,
    ),
}
"""Defaults of each profile: "ideal" is the synchronous task; "ros_gazebo" the paper's loop."""


def resolve_env_profile(profile: str = "ideal", **options) -> LoopOptions:
    """The profile's loop options with the given (non-None) ``options`` overriding them.

    Raises ValueError (one line) on an unknown profile, option or value (``LoopOptions``).
    """
    if profile not in ENV_PROFILES:
        raise ValueError(
            f"Unknown profile {profile!r}; allowed profiles are {tuple(ENV_PROFILES)}."
        )
    unknown = sorted(set(options) - set(ENV_PROFILE_OPTIONS))
    if unknown:
        raise ValueError(
            f"Unknown profile option(s) {unknown}; allowed are {list(ENV_PROFILE_OPTIONS)}."
        )
    return replace(ENV_PROFILES[profile], **{k: v for k, v in options.items() if v is not None})
