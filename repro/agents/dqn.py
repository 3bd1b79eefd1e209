"""Algorithm 1 of the paper: DQN (optionally with a GRU and action skipping).

The paper's pseudo-code, line by line, for S seeds trained in lockstep (S = 1 is one run):

    1  replay memory D of capacity N          -> ``self.replays`` (one per seed)
    2  Q with random weights                  -> ``self.online`` (+ ``self.target``)
    3  for episode = 1, M                     -> repro.train (the loop)
    4    s_1 = {x_1}, phi_1 = phi(s_1)        -> ``begin_episode``: the window of the last H
                                                 observations (``History``), padded at the
                                                 episode start
    5    for t = 1, T
    6-8    a_t = random w.p. epsilon, else     -> ``act`` (lines 7-8: ``skip_or_decide``,
             a_{t-1} if t mod skip != 0,           the rule evaluation uses too)
             argmax_a Q(phi_t, a) otherwise
    9-11   execute, observe r_t, store        -> ``observe``
    12-14  sample a minibatch, y_j, one        -> ``learn`` (or, with the ROBOTIS
           gradient step on (y_j - Q)^2            options, ``repro.agents.robotis``)
         end of episode: epsilon decay,       -> ``end_episode``
         (target sync per episode, option)

Targets: y = r + gamma * max_a' Q_target(s', a') with no bootstrap after a collision (a true
terminal); a time-limit truncation is not terminal and bootstraps. Each seed owns its RNG
streams (exploration and minibatches: numpy; init and dropout: torch), replay memory,
epsilon and counters, so a seed's run does not depend on which seeds share its batch.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from repro.agents.networks import StackedQNetwork
from repro.agents.optim import StackedRMSprop
from repro.agents.policy import History, skip_or_decide
from repro.agents.replay import ReplayMemory
from repro.agents.robotis import robotis_step
from repro.agents.update import DQNUpdate
from repro.config import AgentConfig, ConfigError

AGENT_STREAM = 1  # SeedSequence stream ids: each consumer of a seed gets its own stream
TORCH_STREAM = 2


class NonFiniteError(FloatingPointError):
    """A loss or Q-value became NaN/inf: that seed's run stops rather than train on garbage."""


def seed_streams(seed: int, stream: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([seed, stream])


class DQNAgent:
    """Algorithm 1 for a list of seeds trained in lockstep."""

    def __init__(
        self,
        config: AgentConfig,
        seeds: list[int],
        obs_dim: int,
        num_actions: int,
        device: str = "cpu",
        update_backend: str = "autograd",
    ):
        self.config, self.seeds = config, list(seeds)
        self.obs_dim, self.num_actions = obs_dim, num_actions
        self.device = torch.device(device)
        s = len(self.seeds)
        self.rngs = [np.random.default_rng(seed_streams(k, AGENT_STREAM)) for k in self.seeds]
        self.torch_gens = [
            torch.Generator().manual_seed(int(seed_streams(k, TORCH_STREAM).generate_state(1)[0]))
            for k in self.seeds
        ]
        net_args = (config.network, obs_dim, num_actions, config.hidden, config.dropout)
        self.online = StackedQNetwork(*net_args, self.torch_gens, config.history)
        self.online.to(self.device)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self.optimizer = StackedRMSprop(
            self.online.parameters(), config.learning_rate, config.rmsprop_rho, config.rmsprop_eps
        )
        # Lines 12-14 (the gradient step): "autograd" (the reference, bit-identical to the
        # committed runs), "fused" / "auto" (one compiled function) or "flat" (opt-in: the
        # fused step over one flat buffer; repro.agents.update).
        # The ROBOTIS learner's step exists only on autograd ("auto" picks it).
        learner = ""  # what the manifests' update path adds
        if config.robotis_update:
            if update_backend in ("fused", "flat"):
                raise ConfigError(
                    "the ROBOTIS learner options run on the autograd update only; "
                    "use --update autograd or auto"
                )
            update_backend, learner = "autograd", "; ROBOTIS learner (repro.agents.robotis)"
        self.update = DQNUpdate(
            self.online, self.target, self.optimizer, config.gamma, update_backend
        )
        self.update.info += learner
        self.replays = [
            ReplayMemory(config.replay_capacity, obs_dim, config.history) for _ in range(s)
        ]
        self.histories = [History(config.history, obs_dim) for _ in range(s)]
        self.epsilon = np.full(s, config.epsilon_start)
        self.t = np.zeros(s, dtype=np.int64)  # step within the episode (0 = first)
        self.prev_action = np.zeros(s, dtype=np.int64)
        self.env_steps = np.zeros(s, dtype=np.int64)
        self.updates = np.zeros(s, dtype=np.int64)
        self.episodes = np.zeros(s, dtype=np.int64)  # completed (the ROBOTIS global_step)
        self.failed: dict[int, str] = {}  # batch index -> why that seed must stop

    # -- acting (Algorithm 1, lines 4 and 6-8) ------------------------------------------------
    def begin_episode(self, k: int, obs: np.ndarray) -> None:
        self.replays[k].start_episode(obs)
        self.histories[k].reset(obs)
        self.t[k] = 0

    @torch.no_grad()
    def q_values(self) -> np.ndarray:
        """Online Q-values (S, A) of every seed's current window (dropout off)."""
        windows = np.stack([h.window for h in self.histories])[:, None]
        q = self.online(torch.from_numpy(windows).to(self.device))[:, 0]
        q = q.cpu().numpy()
        bad = ~np.isfinite(q).all(axis=1)
        if bad.any():  # the seed is stopped by the caller; the others must go on unaffected
            for k in np.flatnonzero(bad):
                self.failed.setdefault(int(k), "non-finite Q-value")
            q[bad] = 0.0
        return q

    def act(self) -> tuple[np.ndarray, np.ndarray]:
        """Actions (S,) by the epsilon / skip rule, and max_a Q (S,) for the logs."""
        q = self.q_values()
        greedy = q.argmax(axis=1)  # argmax_a Q of every seed, in one call
        actions = np.empty(len(self.seeds), dtype=np.int64)
        skip = self.config.action_skip
        for k, rng in enumerate(self.rngs):
            if rng.random() < self.epsilon[k]:
                actions[k] = rng.integers(self.num_actions)
            else:
                actions[k] = skip_or_decide(
                    self.t[k], self.prev_action[k], skip, lambda k=k: greedy[k]
                )
        return actions, q.max(axis=1)

    # -- storing (lines 9-11) -----------------------------------------------------------------
    def observe(
        self, k: int, action: int, reward: float, terminal: bool, next_obs: np.ndarray
    ) -> None:
        self.replays[k].add(action, reward, terminal, next_obs)
        self.histories[k].push(next_obs)
        self.prev_action[k] = action
        self.t[k] += 1
        self.env_steps[k] += 1
        cfg = self.config
        if cfg.target_update == "steps" and self.env_steps[k] % cfg.target_update_steps == 0:
            self.target.copy_from(self.online, [k])

    def end_episode(self, k: int) -> None:
        cfg = self.config
        self.episodes[k] += 1
        self.epsilon[k] = max(cfg.epsilon_min, self.epsilon[k] * cfg.epsilon_decay)
        if cfg.target_update == "per_episode":
            self.target.copy_from(self.online, [k])

    # -- learning (lines 12-14) ---------------------------------------------------------------
    def learn(self) -> np.ndarray:
        """One gradient step for every seed whose replay holds enough transitions.

        Returns the per-seed loss (NaN for seeds that did not train this step).
        """
        cfg = self.config
        s, b, h = len(self.seeds), cfg.batch_size, cfg.history
        ready = np.array([len(r) >= cfg.learning_starts for r in self.replays])
        losses = np.full(s, np.nan)
        if not ready.any():
            return losses
        obs = np.zeros((s, b, h, self.obs_dim), dtype=np.float32)
        next_obs = np.zeros_like(obs)
        action = np.zeros((s, b), dtype=np.int64)
        reward = np.zeros((s, b), dtype=np.float32)
        terminal = np.zeros((s, b), dtype=np.float32)
        for k in np.flatnonzero(ready):
            batch = self.replays[k].sample(b, self.rngs[k])
            obs[k], action[k], reward[k] = batch.obs, batch.action, batch.reward
            terminal[k], next_obs[k] = batch.terminal, batch.next_obs
        if cfg.robotis_update:
            losses_now = robotis_step(
                self, obs, action, reward, terminal, next_obs, ready, self.online_targets()
            )
        else:
            masks = self._dropout_masks(b, ready)
            losses_now = self.update(obs, action, reward, terminal, next_obs, ready, masks)
        bad = ready & ~np.isfinite(losses_now)
        for k in np.flatnonzero(bad):  # no step was applied to them; the caller stops them
            self.failed.setdefault(int(k), "non-finite loss")
        ready = ready & ~bad
        self.updates[ready] += 1
        losses[ready] = losses_now[ready]
        return losses

    def online_targets(self) -> np.ndarray:
        """(S,) whether this step's TD targets bootstrap from the online net: ROBOTIS's
        ``global_step <= 2000``, its global_step being the env steps before this one that
        did not end an episode (its loop breaks before counting an episode's last step)."""
        limit = self.config.online_targets_steps
        global_step = self.env_steps - 1 - self.episodes
        return (global_step <= limit) if limit > 0 else np.zeros(len(self.seeds), bool)

    def _dropout_masks(self, batch: int, ready: np.ndarray) -> torch.Tensor | None:
        """Per-seed dropout masks from each seed's own generator; a seed that does not train
        this step draws nothing, so its stream does not depend on its batch."""
        p = self.config.dropout
        if not self.online.architecture.dropout or p == 0.0:
            return None
        shape = (batch, self.config.hidden)
        keep = torch.stack(
            [
                torch.rand(shape, generator=g) >= p if r else torch.ones(shape, dtype=torch.bool)
                for g, r in zip(self.torch_gens, ready, strict=True)
            ]
        )
        return (keep.to(torch.float32) / (1.0 - p)).to(self.device)

    # -- seeds leaving the batch, snapshots ---------------------------------------------------
    def drop(self, leaving: list[int]) -> None:
        """The seeds at batch indices ``leaving`` (finished or failed) leave the batch."""
        indices = [k for k in range(len(self.seeds)) if k not in set(leaving)]
        self.update.select(indices)  # the networks and the optimizer state
        for name in ("seeds", "rngs", "torch_gens", "replays", "histories"):
            setattr(self, name, [getattr(self, name)[i] for i in indices])
        for name in ("epsilon", "t", "prev_action", "env_steps", "updates", "episodes"):
            setattr(self, name, getattr(self, name)[indices])
        self.failed = {indices.index(k): why for k, why in self.failed.items() if k in indices}

    def seed_state(self, k: int) -> dict:
        """Seed k's tensors and scalars (its replay memory is saved separately, in chunks)."""
        state = {
            "seed": self.seeds[k],
            "online": self.online.model_state(k),
            "target": self.target.model_state(k),
            "square_avg": self.optimizer.state_slice(k),
            "epsilon": float(self.epsilon[k]),
            "t": int(self.t[k]),
            "prev_action": int(self.prev_action[k]),
            "env_steps": int(self.env_steps[k]),
            "updates": int(self.updates[k]),
            "episodes": int(self.episodes[k]),
            "numpy_rng": self.rngs[k].bit_generator.state,
            "torch_rng": self.torch_gens[k].get_state(),
        }
        return state

    def load_seed_state(self, k: int, state: dict) -> None:
        if state["seed"] != self.seeds[k]:
            raise ValueError(f"snapshot of seed {state['seed']} loaded into seed {self.seeds[k]}")
        self.online.load_model_state(k, state["online"])
        self.target.load_model_state(k, state["target"])
        self.optimizer.load_state_slice(k, state["square_avg"])
        self.epsilon[k] = state["epsilon"]
        self.t[k] = state["t"]
        self.prev_action[k] = state["prev_action"]
        self.env_steps[k] = state["env_steps"]
        self.updates[k] = state["updates"]
        # Snapshots from before the counter existed are of runs without the ROBOTIS options,
        # which do not read it.
        self.episodes[k] = state.get("episodes", 0)
        self.rngs[k].bit_generator.state = state["numpy_rng"]
        self.torch_gens[k].set_state(state["torch_rng"])
