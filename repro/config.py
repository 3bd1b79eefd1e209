"""Every hyperparameter in one place, each with where its value comes from.

Sources: "paper" = Kim, Nengroo, Har, Table III / Algorithm 1 / Section III; "ROBOTIS" =
the turtlebot3_machine_learning stage-1 example the paper builds on (its code is the
evidence for the paper's typos); "ours" = a choice this package had to make.

The three methods of the paper differ only by ``AgentConfig`` fields (network, history,
action_skip): see ``METHODS``.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import math
import os
from dataclasses import dataclass, field

from repro import schema
from repro.schema import (
    ENV_PROFILE_OPTIONS,
    MAX_TIME_LIMIT,
    LoopOptions,
    resolve_env_profile,
    time_limit_problem,
)

ENV_OPTIONS = ("lidar_noise", "collision_penalty", "goal_reward")
PROFILE_FIELDS = ("profile", *ENV_PROFILE_OPTIONS)
"""TaskConfig fields of the env profile; left out of ``to_dict`` while at their defaults, so
that the configs (and snapshot checks) of ideal runs read exactly as before they existed."""
ROBOTIS_TASK_FIELDS = ("decision_limit",)
ROBOTIS_AGENT_FIELDS = ("online_targets_steps", "terminal_rows", "loss_outputs", "fit_steps")
"""The ROBOTIS learning rule's options (``LEARNERS``); like PROFILE_FIELDS, left out of
``to_dict`` (and the conditions sweep's task specs) while at their defaults, so that the runs
made before they existed read exactly as they did."""
# Bytes per replay row (repro.agents.replay.ReplayMemory): a float32 observation of 26
# values, then action (int64), reward (float32), terminal and is_transition (bool), step.
REPLAY_ROW_BYTES = 26 * 4 + 8 + 4 + 1 + 1 + 8


class ConfigError(ValueError):
    """An invalid configuration value (the CLI reports it in one line, exit status 2)."""


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_types(obj) -> None:
    """Every field of a config dataclass has its annotated type: ints are ints (not bools,
    not floats, not strings), floats are finite numbers (stored as float), strings are
    strings. Nested configs and tuples are checked by their owner."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.type == "int":
            _check(_is_int(value), f"{f.name} must be an integer, got {value!r}")
        elif f.type == "float":
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            try:
                ok = ok and math.isfinite(float(value))
            except OverflowError:
                ok = False
            _check(ok, f"{f.name} must be a finite number, got {value!r}")
            object.__setattr__(obj, f.name, float(value))
        elif f.type == "str":
            _check(isinstance(value, str), f"{f.name} must be a string, got {value!r}")
        elif f.type == "bool":
            _check(isinstance(value, bool), f"{f.name} must be true or false, got {value!r}")


def physical_memory_bytes() -> int | None:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


@dataclass(frozen=True)
class TaskConfig:
    """The navigation task (``repro.env.load`` arguments)."""

    stage: int = 1
    """1 = walls only (the paper's testbed); 2 = four static cylinders (extension). [paper]"""
    time_limit: float = schema.TIME_LIMIT
    """Episode time limit in simulated seconds: 50 s = 250 control steps of 0.2 s. [paper]"""
    lidar_noise: float = schema.TASK_DEFAULTS["lidar_noise"]
    """Gaussian range noise sigma in m (Gazebo LDS-01 model: 0.01). [ROBOTIS]"""
    collision_penalty: float = schema.TASK_DEFAULTS["collision_penalty"]
    """Reward of a collision; the episode ends with discount 0. [paper; ROBOTIS used -200]"""
    goal_reward: float = schema.TASK_DEFAULTS["goal_reward"]
    """Reward for reaching the goal; a new goal is spawned and the episode goes on. [ROBOTIS]"""
    # The ROS-Gazebo loop (reference facts section 7; repro/env/README_ENV.md). `profile`
    # sets the defaults of the options below; an option that is not None overrides it.
    profile: str = "ideal"
    """'ideal': synchronous 0.2 s steps [ours]; 'ros_gazebo': the loop the paper ran. [ROBOTIS]"""
    compute_latency: float | None = None
    """s from a scan to the next command (ideal 0, ros_gazebo 0.15: an estimate). [ROBOTIS loop]"""
    latency_jitter: float | None = None
    """Latency drawn from [C - j, C + j] each step (ideal 0, ros_gazebo 0.05). [ours]"""
    beam_layout: str | None = None
    """'uniform' k*15 deg (ideal) or 'gazebo' k*2pi/23 (ros_gazebo). [turtlebot3 xacro]"""
    near_range: str | None = None
    """True range < 0.12 m: 'clip' to 0.12 (ideal) or 'no_hit' = 3.5. [Gazebo MultiRayShape]"""
    collision_rule: str | None = None
    """'contact_or_range' (ideal) or 'scan': 0 < min(scan) < 0.13 (ros_gazebo). [ROBOTIS]"""
    wheel_acceleration: float | None = None
    """m/s^2 of rim speed at 30 Hz, 0 = unlimited (ros_gazebo 1.0). [gazebo_ros_diff_drive]"""
    odometry: str | None = None
    """'wheel' (ideal) or 'ground_truth_30hz', rounded to 0.01 (ros_gazebo). [ROBOTIS, xacro]"""
    stop_on_goal: bool | None = None
    """Stand after a goal until the next command (ros_gazebo True). [ROBOTIS setReward]"""
    decision_limit: int | None = None
    """Agent steps after which an episode is truncated (discount 1, not stored as terminal),
    besides ``time_limit``; None = none. ROBOTIS: ``if t >= 500: done`` after step t counted
    from 0, so 501 steps. [ROBOTIS]"""

    def __post_init__(self):
        _check(
            _is_int(self.stage) and self.stage in (1, 2, 3),
            f"stage must be one of 1, 2, 3, got {self.stage!r}",
        )
        _check_types(self)
        _check(
            time_limit_problem(self.time_limit) is None, time_limit_problem(self.time_limit) or ""
        )
        _check(
            self.time_limit <= MAX_TIME_LIMIT,
            f"time_limit must be <= {MAX_TIME_LIMIT:g} s, got {self.time_limit!r}",
        )
        _check(self.lidar_noise >= 0, f"lidar_noise must be >= 0, got {self.lidar_noise!r}")
        _check(
            self.decision_limit is None
            or (_is_int(self.decision_limit) and self.decision_limit >= 1),
            f"decision_limit must be an integer >= 1 or null, got {self.decision_limit!r}",
        )
        try:
            self.profile_options()
        except ValueError as e:
            raise ConfigError(str(e)) from None

    def profile_options(self) -> LoopOptions:
        """The resolved values of every profile option (the profile's, then overrides)."""
        return resolve_env_profile(
            self.profile, **{name: getattr(self, name) for name in ENV_PROFILE_OPTIONS}
        )

    def env_options(self) -> dict:
        """Keyword arguments of ``repro.env.load`` besides stage, seed and time_limit."""
        options = {name: getattr(self, name) for name in ENV_OPTIONS}
        if self.decision_limit is not None:
            options["decision_limit"] = self.decision_limit
        if self.profile != "ideal":
            options["profile"] = self.profile
        for name in ENV_PROFILE_OPTIONS:
            if getattr(self, name) is not None:
                options[name] = getattr(self, name)
        return options


MAX_HIDDEN = 4096
"""The widest hidden layer a config may ask for (64 times the paper's): a GRU of 4096 units
holds 100 M weights; far wider ones fail to allocate, with a traceback."""


SLURM_DEFAULTS = {"time": 240, "cpus": 1}
"""A SLURM grid's job time limit (minutes) and cpus per task (``repro.grid``; the CLI's
defaults)."""


@dataclass(frozen=True)
class AgentConfig:
    """Algorithm 1 (DQN, optionally with a GRU over a window and action skipping)."""

    network: str = "mlp"
    """'mlp': (26 x history)-64-64-dropout-5, the window's observations concatenated
    [ROBOTIS, history 1]; 'gru': time-distributed 26->64 relu, GRU(64), 64 relu, 5
    [paper Fig. 2]."""
    history: int = 1
    """Observations per network input (the window); 4 for the GRU methods. [paper]"""
    action_skip: int = 1
    """A new greedy action only when t mod action_skip == 0, else repeat a_{t-1}. 10 for the
    proposed method [paper]. t counts control steps within the episode from 0, so the first
    step of every episode is a decision step (Algorithm 1's t=1 has no a_0 to repeat)."""
    hidden: int = 64
    """Width of every hidden layer and of the GRU state. [ROBOTIS / paper]"""
    dropout: float = 0.2
    """Dropout before the MLP's output layer, active only in training updates. [ROBOTIS]"""
    gamma: float = 0.99
    """Discount factor. [paper, ROBOTIS]"""
    learning_rate: float = 2.5e-4
    """RMSprop step size. The paper prints 0.75 (cannot train a DQN; a typo). [ROBOTIS]"""
    rmsprop_rho: float = 0.9
    """RMSprop decay of the squared-gradient average (torch ``alpha``). [ROBOTIS]"""
    rmsprop_eps: float = 1e-6
    """RMSprop epsilon. [ROBOTIS]"""
    batch_size: int = 64
    """Minibatch size. [paper, ROBOTIS]"""
    replay_capacity: int = 1_000_000
    """Replay memory size in stored steps. [ROBOTIS]"""
    learning_starts: int = 64
    """Gradient steps begin once this many transitions are stored. [ROBOTIS train_start]"""
    epsilon_start: float = 1.0
    """Initial exploration rate. The paper prints 1.5 (not a probability; a typo). [ROBOTIS]"""
    epsilon_decay: float = 0.99
    """Epsilon is multiplied by this after every episode. [paper, ROBOTIS]"""
    epsilon_min: float = 0.05
    """Floor of epsilon (reached after 299 episodes). [paper, ROBOTIS]"""
    target_update: str = "steps"
    """'steps': copy online -> target every ``target_update_steps`` env steps [paper Table III];
    'per_episode': after every episode, what the ROBOTIS code does."""
    target_update_steps: int = 2000
    """Env steps between target syncs when target_update='steps'. [paper]"""
    # The ROBOTIS learning rule (turtlebot3_machine_learning 33064da, nodes/
    # turtlebot3_dqn_stage_1: trainModel and its loop), where it differs from Algorithm 1.
    # Each is off by default; LEARNERS["robotis"] switches them all on (repro.agents.robotis).
    online_targets_steps: int = 0
    """TD targets bootstrap from the online net (dropout off) while the env steps so far, not
    counting each episode's last, are <= this; 0 = always the target net [paper]. ROBOTIS:
    ``trainModel()`` without ``target`` while ``global_step <= 2000``. [ROBOTIS]"""
    terminal_rows: bool = False
    """Each terminal transition of a minibatch adds a training row: its next window, with
    the reward as the target of every output. [ROBOTIS trainModel]"""
    loss_outputs: str = "taken"
    """'taken': squared error of the taken action's Q [paper Algorithm 1]; 'all': Keras
    ``mse`` over every output, the untaken ones targeting the online net's own prediction
    (``predict``: dropout off). [ROBOTIS]"""
    fit_steps: str = "one"
    """'one': one gradient step per minibatch [paper]; 'keras_fit': the minibatch and its
    extra rows shuffled and split into batches of ``batch_size``, one step each (two when
    there is an extra row), as ``fit(X, Y, batch_size=64, epochs=1)``. [ROBOTIS]"""

    def __post_init__(self):
        _check_types(self)
        _check(
            self.network in schema.NETWORKS,
            f"network must be one of {list(schema.NETWORKS)}, got {self.network!r}",
        )
        for name in (
            "history",
            "action_skip",
            "hidden",
            "batch_size",
            "replay_capacity",
            "learning_starts",
            "target_update_steps",
        ):
            value = getattr(self, name)
            _check(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                f"{name} must be an integer >= 1, got {value!r}",
            )
        _check(
            self.hidden <= MAX_HIDDEN,
            f"hidden must be <= {MAX_HIDDEN} (the paper's is 64), got {self.hidden!r}",
        )
        _check(0.0 <= self.dropout < 1.0, f"dropout must be in [0, 1), got {self.dropout!r}")
        _check(0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma!r}")
        _check(self.learning_rate > 0, f"learning_rate must be > 0, got {self.learning_rate!r}")
        _check(
            0.0 < self.rmsprop_rho < 1.0, f"rmsprop_rho must be in (0, 1), got {self.rmsprop_rho!r}"
        )
        _check(self.rmsprop_eps > 0, f"rmsprop_eps must be > 0, got {self.rmsprop_eps!r}")
        memory = physical_memory_bytes()
        need = self.replay_capacity * REPLAY_ROW_BYTES
        _check(
            memory is None or need <= memory,
            f"replay_capacity {self.replay_capacity} needs {need / 2**30:.3g} GiB per seed, "
            f"more than this machine's {(memory or 0) / 2**30:.3g} GiB of memory",
        )
        _check(
            0.0 <= self.epsilon_start <= 1.0,
            f"epsilon_start must be a probability in [0, 1], got {self.epsilon_start!r}",
        )
        _check(
            0.0 <= self.epsilon_min <= 1.0,
            f"epsilon_min must be a probability in [0, 1], got {self.epsilon_min!r}",
        )
        _check(
            0.0 < self.epsilon_decay <= 1.0,
            f"epsilon_decay must be in (0, 1], got {self.epsilon_decay!r}",
        )
        _check(
            self.batch_size <= self.replay_capacity,
            f"batch_size ({self.batch_size}) must not exceed replay_capacity "
            f"({self.replay_capacity})",
        )
        _check(
            self.learning_starts < self.replay_capacity,
            f"learning_starts ({self.learning_starts}) must be below replay_capacity "
            f"({self.replay_capacity}): the replay holds at most capacity - 1 transitions, "
            "so no gradient step would ever be taken",
        )
        _check(
            self.target_update in ("steps", "per_episode"),
            f"target_update must be 'steps' or 'per_episode', got {self.target_update!r}",
        )
        _check(
            _is_int(self.online_targets_steps) and self.online_targets_steps >= 0,
            f"online_targets_steps must be an integer >= 0, got {self.online_targets_steps!r}",
        )
        _check(
            self.loss_outputs in ("taken", "all"),
            f"loss_outputs must be 'taken' or 'all', got {self.loss_outputs!r}",
        )
        _check(
            self.fit_steps in ("one", "keras_fit"),
            f"fit_steps must be 'one' or 'keras_fit', got {self.fit_steps!r}",
        )

    @property
    def robotis_update(self) -> bool:
        """Whether the gradient step is ROBOTIS's (``repro.agents.robotis``), not Algorithm 1's."""
        defaults = AgentConfig.__dataclass_fields__
        return any(getattr(self, n) != defaults[n].default for n in ROBOTIS_AGENT_FIELDS)


# One agent config per method, from its fields in repro.schema.METHOD_FIELDS (names,
# labels, order and the ablations' parents live there).
METHODS: dict[str, AgentConfig] = {
    name: AgentConfig(**fields) for name, fields in schema.METHOD_FIELDS.items()
}


MAX_EVAL_EPISODES = 100_000
"""The most evaluation cases a run or an evaluation may have (1000 times Table IV's 100): more
cannot be meant, and their cases alone would take gigabytes and hours to build."""


def check_eval_episodes(value, name: str = "eval_episodes") -> None:
    _check(
        _is_int(value) and 1 <= value <= MAX_EVAL_EPISODES,
        f"{name} must be an integer in [1, {MAX_EVAL_EPISODES}], got {value!r}",
    )


# Learning rules: presets of fields, applied before a run's own overrides, so each element
# can be switched off alone (make_run_config(method, learner="robotis", agent={...})).
LEARNERS: dict[str, dict] = {
    "paper": {},
    # The ROBOTIS stage-1 example the paper builds on (turtlebot3_machine_learning 33064da).
    # The collision reward is setReward's -200; a time-out after 501 decisions
    # (decision_limit), with a time limit that never binds before it (a step spans at most
    # two 0.2 s ticks under the loop's latency, so 501 steps < 201 s).
    "robotis": {
        "agent": {
            "online_targets_steps": 2000,
            "target_update": "per_episode",
            "terminal_rows": True,
            "loss_outputs": "all",
            "fit_steps": "keras_fit",
        },
        "task": {"collision_penalty": -200.0, "decision_limit": 501, "time_limit": 1000.0},
    },
}


EVAL_SEED = 20_240_001
"""Seed of the fixed evaluation cases; disjoint from training seeds (which are < 10**6)."""


@dataclass(frozen=True)
class RunConfig:
    """One training run: a method on a task for some episodes, evaluated at checkpoints."""

    method: str = "dqn_gru_skip"
    agent: AgentConfig = field(default_factory=lambda: METHODS["dqn_gru_skip"])
    task: TaskConfig = field(default_factory=TaskConfig)
    episodes: int = 3000
    """Training episodes. [paper: results after 500, 1000 and 3000]"""
    checkpoints: tuple[int, ...] = (500, 1000, 3000)
    """Episodes after which the weights are saved and evaluated. [paper Table IV]"""
    eval_episodes: int = 100
    """Fixed evaluation cases per checkpoint. [ours: the paper does not say]"""
    eval_seed: int = EVAL_SEED
    snapshot_every: int = 100
    """Episodes between resume snapshots. [ours]"""

    def __post_init__(self):
        _check(isinstance(self.method, str), f"method must be a string, got {self.method!r}")
        _check(isinstance(self.agent, AgentConfig), f"agent must be an object, got {self.agent!r}")
        _check(isinstance(self.task, TaskConfig), f"task must be an object, got {self.task!r}")
        check_eval_episodes(self.eval_episodes)
        for name in ("episodes", "snapshot_every"):
            value = getattr(self, name)
            _check(
                isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                f"{name} must be an integer >= 1, got {value!r}",
            )
        _check(
            _is_int(self.eval_seed) and 0 <= self.eval_seed < 2**32,
            f"eval_seed must be an integer in [0, 2**32), got {self.eval_seed!r}",
        )
        _check(
            isinstance(self.checkpoints, (list, tuple)),
            f"checkpoints must be a list of positive integers, got {self.checkpoints!r}",
        )
        cps = tuple(self.checkpoints)
        _check(
            len(cps) >= 1 and all(_is_int(c) and c >= 1 for c in cps),
            f"checkpoints must be positive integers, got {cps!r}",
        )
        _check(
            all(a < b for a, b in zip(cps, cps[1:], strict=False)),
            f"checkpoints must be strictly increasing, got {cps!r}",
        )
        _check(
            cps[-1] <= self.episodes,
            f"checkpoints must not exceed episodes ({self.episodes}), got {cps!r}",
        )

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["task"] = task_dict(self.task, PROFILE_FIELDS + ROBOTIS_TASK_FIELDS)
        agent_defaults = AgentConfig()
        for name in ROBOTIS_AGENT_FIELDS:
            if d["agent"][name] == getattr(agent_defaults, name):
                del d["agent"][name]
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def task_dict(task: TaskConfig, omit_at_default=ROBOTIS_TASK_FIELDS) -> dict:
    """``task``'s fields, less those of ``omit_at_default`` that hold their default."""
    d = dataclasses.asdict(task)
    defaults = TaskConfig()
    for name in omit_at_default:
        if d[name] == getattr(defaults, name):
            del d[name]
    return d


def make_run_config(method: str, learner: str = "paper", **overrides) -> RunConfig:
    """The preset for ``method`` under ``learner`` (``LEARNERS``), with run-level (and
    ``agent``/``task`` dict) overrides applied after the learner's."""
    if method not in METHODS:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    if learner not in LEARNERS:
        raise ConfigError(f"unknown learner {learner!r}; choose from {', '.join(LEARNERS)}")
    for part, fields in LEARNERS[learner].items():
        given = overrides.get(part, {})
        _check(isinstance(given, dict), f"{part} must be a JSON object of options, got {given!r}")
        overrides[part] = {**fields, **given}
    agent = METHODS[method]
    task = TaskConfig()
    if "agent" in overrides:
        agent = _replace(agent, overrides.pop("agent"), "agent")
    if "task" in overrides:
        task = derive_task(task, overrides.pop("task"))
    if isinstance(overrides.get("checkpoints"), list):
        overrides["checkpoints"] = tuple(overrides["checkpoints"])
    known = {f.name for f in dataclasses.fields(RunConfig)} - {"method", "agent", "task"}
    unknown = set(overrides) - known
    _check(not unknown, f"unknown run option(s) {sorted(unknown)}; allowed: {sorted(known)}")
    return RunConfig(method=method, agent=agent, task=task, **overrides)


@functools.cache
def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a config dataclass (the CLI's help texts)."""
    tree = ast.parse(inspect.getsource(cls))
    docs, body = {}, tree.body[0].body
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _replace(obj, changes: dict, what: str):
    _check(isinstance(changes, dict), f"{what} must be a JSON object of options, got {changes!r}")
    allowed = {f.name for f in dataclasses.fields(obj)}
    unknown = set(changes) - allowed
    _check(not unknown, f"unknown {what} option(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    return dataclasses.replace(obj, **changes)


def derive_task(base: TaskConfig, changes: dict) -> TaskConfig:
    """``base`` with ``changes`` ({TaskConfig field: value}), validated as any TaskConfig:
    the one way a task is derived (a config file and the CLI's flags, ``record``'s and
    ``evaluate``'s --stage/--profile, a sweep condition). A ``profile`` among the changes
    brings its own loop options: ``base``'s overrides of them are dropped unless
    ``changes`` gives them too."""
    if isinstance(changes, dict) and "profile" in changes:  # else _replace names the problem
        changes = {**dict.fromkeys(ENV_PROFILE_OPTIONS), **changes}
    return _replace(base, changes, "task")


def run_config_from_dict(d: dict) -> RunConfig:
    """Inverse of ``RunConfig.to_dict`` (e.g. from a manifest or a config file)."""
    d = dict(d)
    method = d.pop("method")
    agent = d.pop("agent", None)
    task = d.pop("task", None)
    cfg = make_run_config(method, **d)
    if agent is not None:
        cfg = dataclasses.replace(cfg, agent=_replace(AgentConfig(), agent, "agent"))
    if task is not None:
        cfg = dataclasses.replace(cfg, task=derive_task(TaskConfig(), task))
    return cfg
