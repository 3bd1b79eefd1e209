"""Acting: the observation window, the skip rule, and policies that drive one env.

``skip_or_decide`` is Algorithm 1's lines 7-8, the one rule that training (``DQNAgent.act``,
after its epsilon draw) and evaluation (every ``Policy``) both use. A ``Policy`` acts in
one episode of one env at a time:

    action = policy.reset(first_observation)   # at an episode start
    action = policy(observation)               # at every later step

``GreedyPolicy`` is a trained Q-network with its method's window and skip rule (dropout off,
no exploration); ``HeadingRule`` is the memoryless reference that ignores the LiDAR.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch


def skip_or_decide(t: int, previous_action: int, action_skip: int, decide) -> int:
    """Algorithm 1 lines 7-8: a_{t-1} when t mod skip != 0, else ``decide()`` (argmax_a Q).

    ``t`` counts steps within the episode from 0, so the first step of every episode is a
    decision step (Algorithm 1's t = 1 has no a_0 to repeat).
    """
    if t % action_skip != 0:
        return int(previous_action)
    return int(decide())


class History:
    """The last H observations of the current episode: the network's input window.

    At an episode start every slot holds the first observation (the padding the replay
    memory's windows use too), so a window never mixes two episodes.
    """

    def __init__(self, history: int, obs_dim: int):
        self.window = np.zeros((history, obs_dim), dtype=np.float32)

    def reset(self, obs: np.ndarray) -> None:
        self.window[:] = obs

    def push(self, obs: np.ndarray) -> None:
        self.window[:-1] = self.window[1:]
        self.window[-1] = obs


class Policy:
    """A policy for one env: ``reset(obs)`` at an episode start, ``__call__(obs)`` after.

    Both return the action for the given (current) observation. ``predict`` is the
    Stable-Baselines3 convention, so its ``evaluate_policy`` can drive a gym env with it.
    """

    action_skip: int = 1

    def reset(self, obs: np.ndarray) -> int:
        self.t = 0
        self.previous_action = 0
        self._start(np.asarray(obs, dtype=np.float32))
        return self._act()

    def __call__(self, obs: np.ndarray) -> int:
        if not hasattr(self, "t"):
            raise RuntimeError(
                "call policy.reset(first_observation) at the start of each episode, "
                "then policy(observation) at every later step"
            )
        self._push(np.asarray(obs, dtype=np.float32))
        return self._act()

    def _act(self) -> int:
        action = skip_or_decide(self.t, self.previous_action, self.action_skip, self._decide)
        self.previous_action = action
        self.t += 1
        return action

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """(action(s), state) as Stable-Baselines3's ``BasePolicy.predict`` returns them.

        ``obs`` is one observation (26,) or one per env of a vectorised env (n_envs, 26);
        each env gets its own window and skip counter (env 0 is this policy itself), and an
        env whose ``episode_start`` flag is set begins a new episode. Without flags, a call
        with ``state`` None starts every env (SB3's first call). The policy is greedy:
        ``deterministic=False`` is refused rather than ignored.
        """
        if not deterministic:
            raise ValueError("this policy is greedy: predict(..., deterministic=True)")
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        batch = obs[None] if single else obs
        n = batch.shape[0]
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(n)
        else:
            starts = np.full(n, state is None)
        while len(self._envs()) < n:
            self._env_policies.append(self._fork())
        actions = np.array(
            [
                p.reset(o) if start or not hasattr(p, "t") else p(o)
                for p, o, start in zip(self._envs()[:n], batch, starts, strict=True)
            ],
            dtype=np.int64,
        )
        return (actions[0] if single else actions), True

    def _envs(self) -> list:
        if "_env_policies" not in self.__dict__:
            self._env_policies = []
        return [self, *self._env_policies]

    def _fork(self):
        """A copy for another env: the same network and rule, its own episode state."""
        other = copy.copy(self)
        for name in ("t", "previous_action", "_obs", "_env_policies"):
            other.__dict__.pop(name, None)
        other._new_episode_state()
        return other

    def _new_episode_state(self) -> None:
        """Give a fork its own per-episode buffers (the window, for a network)."""

    # subclasses
    def _start(self, obs: np.ndarray) -> None:
        self._obs = obs

    def _push(self, obs: np.ndarray) -> None:
        self._obs = obs

    def _decide(self) -> int:
        raise NotImplementedError


class GreedyPolicy(Policy):
    """A trained Q-network acting greedily: its method's window and skip rule, dropout off.

    ``net`` is a one-model ``StackedQNetwork`` (e.g. from ``repro.runs.load_checkpoint``).
    """

    def __init__(self, net, history: int, action_skip: int):
        if net.num_models != 1:
            raise ValueError(f"GreedyPolicy takes one model, got {net.num_models}")
        self.net, self.action_skip = net, action_skip
        self.device = next(net.parameters()).device
        self.history = History(history, net.obs_dim)

    def _start(self, obs):
        self.history.reset(obs)

    def _push(self, obs):
        self.history.push(obs)

    def _new_episode_state(self) -> None:
        self.history = History(self.history.window.shape[0], self.net.obs_dim)

    @torch.no_grad()
    def q_values(self, obs: np.ndarray | None = None) -> np.ndarray:
        """Q-values (5,) of the current window, or of the window with ``obs`` pushed
        (without changing this policy's state)."""
        window = self.history.window
        if obs is not None:
            window = np.concatenate([window[1:], np.asarray(obs, np.float32)[None]])
        x = torch.from_numpy(np.ascontiguousarray(window)[None, None]).to(self.device)
        return self.net(x)[0, 0].cpu().numpy()

    def _decide(self) -> int:
        return int(np.argmax(self.q_values()))


class HeadingRule(Policy):
    """The memoryless reference: turn toward the goal, ignore the LiDAR. Not learned.

    ``a = clip(2 - round(phi / (pi/8)), 0, 4)`` from the observed heading error phi: the
    action whose turn rate best cancels it within one 0.2 s step at the reward's pi/8
    resolution. ``action_skip`` holds each decision for that many steps, as the
    skipping agents do.
    """

    def __init__(self, action_skip: int = 1):
        if isinstance(action_skip, bool) or not isinstance(action_skip, int) or action_skip < 1:
            raise ValueError(f"action_skip must be an integer >= 1, got {action_skip!r}")
        self.action_skip = action_skip

    def _decide(self) -> int:
        phi = float(self._obs[-2])  # the observation ends with heading, distance
        return int(min(4, max(0, 2 - round(phi / (math.pi / 8)))))


class ClearanceRule(HeadingRule):
    """The LiDAR reference: the heading rule, unless an obstacle is in the robot's path; then
    the hardest turn toward the freer side. Not learned. Written from the robot's geometry
    and the collision rule before any run it is compared with, never tuned on evaluation
    cases (constants in ``clearance_constants``).

    In the path: a beam within 90 deg of ahead whose hit point (range r at angle theta from
    the heading) lies in the strip ahead, ``r cos(theta) < clearance`` and
    ``|r sin(theta)| < half_width``. The freer side: left (0 < theta < 90 deg) or right,
    whichever has the larger mean range over its beams (left on a tie). With the path free,
    the heading rule's turn is taken only toward a side with no beam closer than the
    clearance; else the robot goes straight (so that it does not turn back into what it just
    avoided). ``beam_angles`` are the task's beam directions (``repro.env.BEAM_ANGLES``).
    """

    def __init__(self, beam_angles, action_skip: int = 1, clearance=None, half_width=None):
        super().__init__(action_skip)
        defaults = clearance_constants()
        self.clearance = defaults["clearance"] if clearance is None else float(clearance)
        self.half_width = defaults["half_width"] if half_width is None else float(half_width)
        theta = np.arctan2(np.sin(beam_angles), np.cos(beam_angles))  # (-pi, pi], 0 = ahead
        self._ahead = np.abs(theta) < math.pi / 2
        self._cos, self._sin = np.cos(theta), np.sin(theta)
        self._left = self._ahead & (theta > 0)
        self._right = self._ahead & (theta < 0)
        self._n = len(theta)

    def blocked(self) -> bool:
        r = self._obs[: self._n].astype(np.float64)
        in_strip = (r * self._cos < self.clearance) & (np.abs(r * self._sin) < self.half_width)
        return bool((in_strip & self._ahead).any())

    def _decide(self) -> int:
        r = self._obs[: self._n]
        if self.blocked():
            left, right = float(r[self._left].mean()), float(r[self._right].mean())
            return 0 if left >= right else 4  # +1.5 rad/s (left) or -1.5 rad/s (right)
        action = super()._decide()
        near = r < self.clearance
        if (action < 2 and (near & self._left).any()) or (
            action > 2 and (near & self._right).any()
        ):
            return 2  # straight: no turn toward a side with an obstacle within the clearance
        return action


def clearance_constants() -> dict[str, float]:
    """The clearance rule's constants, each from the robot or the task, not from results.

    half_width: the collision range (0.13 m: a scan reading below it is a collision), which
    exceeds the robot's half width. clearance: that range, plus the radius of the hardest
    turn at the constant speed (0.15 m/s / 1.5 rad/s = 0.10 m: how far ahead the turn still
    carries the robot), plus the travel of two control steps (2 x 0.2 s x 0.15 m/s = 0.06 m:
    the step the command waits for under latency and the step it lasts): 0.29 m.
    """
    from repro.env.navigation import ANGULAR_VELOCITIES, LINEAR_VELOCITY
    from repro.schema import CONTROL_TIMESTEP, TASK_DEFAULTS

    collision = TASK_DEFAULTS["collision_range"]
    turn_radius = LINEAR_VELOCITY / max(ANGULAR_VELOCITIES)
    travel = 2 * CONTROL_TIMESTEP * LINEAR_VELOCITY
    return {"half_width": collision, "clearance": collision + turn_radius + travel}
