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
        self._push(np.asarray(obs, dtype=np.float32))
        return self._act()

    def _act(self) -> int:
        action = skip_or_decide(self.t, self.previous_action, self.action_skip, self._decide)
        self.previous_action = action
        self.t += 1
        return action

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        """(action, state) as Stable-Baselines3's ``BasePolicy.predict`` returns them.

        A vectorised gym env passes observations (n_envs, 26) with ``episode_start`` flags;
        this policy follows one env, so it takes n_envs == 1 (or a single observation).
        """
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        if not single and obs.shape[0] != 1:
            raise ValueError(f"a Policy drives one env; got {obs.shape[0]} observations")
        flat = obs if single else obs[0]
        start = state is None if episode_start is None else bool(np.asarray(episode_start).any())
        action = self.reset(flat) if start or not hasattr(self, "t") else self(flat)
        return (np.int64(action) if single else np.array([action])), True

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
