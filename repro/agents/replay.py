"""Replay memory that stores each observation once and rebuilds H-observation windows.

Rows are observations in the order they happened. A row that is followed by another row of
the same episode is a transition: it also holds the action taken, the reward received and
whether the next observation was terminal (a collision). The last row of an episode (its
final observation) is stored but never sampled as a transition. ``step`` is the row's index
within its episode, so a window never crosses an episode start: older slots are padded with
the episode's first observation.

Storage is a ring of ``capacity`` rows indexed by an absolute counter; a row is sampleable
while it, its whole window and its successor are still in the ring.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Batch(NamedTuple):
    """A minibatch of B transitions with H-observation windows."""

    obs: np.ndarray  # (B, H, obs_dim) float32: the windows phi_j
    action: np.ndarray  # (B,) int64
    reward: np.ndarray  # (B,) float32
    terminal: np.ndarray  # (B,) bool: the next observation ended the episode by a collision
    next_obs: np.ndarray  # (B, H, obs_dim) float32: the windows phi_{j+1}


class ReplayMemory:
    def __init__(self, capacity: int, obs_dim: int, history: int):
        if capacity < 2 or history < 1:
            raise ValueError(f"capacity must be >= 2 and history >= 1, got {capacity}, {history}")
        self.capacity, self.obs_dim, self.history = capacity, obs_dim, history
        # np.zeros maps pages lazily: a large, mostly unused capacity costs no memory.
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminal = np.zeros(capacity, dtype=np.bool_)
        self.is_transition = np.zeros(capacity, dtype=np.bool_)
        self.step = np.zeros(capacity, dtype=np.int64)
        self.rows = 0  # absolute count of rows ever written
        self.transitions = 0  # transitions currently stored
        self._offsets = np.arange(history - 1, -1, -1)  # H-1, ..., 0

    def __len__(self) -> int:
        return self.transitions

    def _write_row(self, obs: np.ndarray, step: int) -> None:
        slot = self.rows % self.capacity
        if self.rows >= self.capacity and self.is_transition[slot]:
            self.transitions -= 1  # the oldest transition is overwritten
        self.obs[slot] = obs
        self.step[slot] = step
        self.is_transition[slot] = False
        self.terminal[slot] = False
        self.rows += 1

    def start_episode(self, obs: np.ndarray) -> None:
        """Store an episode's first observation."""
        self._write_row(obs, 0)

    def add(self, action: int, reward: float, terminal: bool, next_obs: np.ndarray) -> None:
        """Complete the newest row's transition and store the next observation."""
        if self.rows == 0:
            raise RuntimeError("add() before start_episode()")
        slot = (self.rows - 1) % self.capacity
        if self.is_transition[slot]:
            raise RuntimeError("add() after the episode's last observation; call start_episode")
        self.action[slot] = action
        self.reward[slot] = reward
        self.terminal[slot] = terminal
        self.is_transition[slot] = True
        self.transitions += 1
        self._write_row(next_obs, int(self.step[slot]) + 1)

    @property
    def _wrapped(self) -> bool:
        """Whether rows were overwritten: before that, a row's ring slot is its number."""
        return self.rows > self.capacity

    def _slots(self, rows: np.ndarray) -> np.ndarray:
        return rows % self.capacity if self._wrapped else rows

    def _window_slots(self, rows: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """Ring slots (len(rows), H) of the windows ending at absolute ``rows`` (at ``slots``)."""
        back = np.minimum(self._offsets, self.step[slots][:, None])  # pad at the episode start
        return self._slots(rows[:, None] - back)

    def _sampleable(self, rows: np.ndarray) -> np.ndarray:
        slots = self._slots(rows)
        ok = self.is_transition[slots] & (rows + 1 < self.rows)
        if not self._wrapped:  # nothing overwritten: every window is still held
            return ok
        window_start = rows - np.minimum(self.history - 1, self.step[slots])
        return ok & (window_start >= self.rows - self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """A uniform minibatch (with replacement) over the sampleable transitions."""
        if self.transitions == 0:
            raise RuntimeError("sample() from an empty replay memory")
        low = max(0, self.rows - self.capacity)
        rows = rng.integers(low, self.rows, size=batch_size)
        bad = ~self._sampleable(rows)
        while bad.any():  # rejection keeps the draw uniform over sampleable rows
            rows[bad] = rng.integers(low, self.rows, size=int(bad.sum()))
            bad = ~self._sampleable(rows)
        slots, after = self._slots(rows), self._slots(rows + 1)
        return Batch(
            np.take(self.obs, self._window_slots(rows, slots), axis=0),  # take: a faster gather
            self.action[slots],
            self.reward[slots],
            self.terminal[slots],
            np.take(self.obs, self._window_slots(rows + 1, after), axis=0),
        )

    # -- snapshots: rows are append-only, so a snapshot stores only the rows added since the
    # previous one (plain arrays, saved with np.savez and loaded with allow_pickle=False);
    # once rows were overwritten since then, the whole ring (capacity rows) is a base chunk.
    FIELDS = ("obs", "action", "reward", "terminal", "is_transition", "step")

    def export_rows(self, start: int, end: int) -> dict[str, np.ndarray]:
        """Copies of absolute rows [start, end), which must still be in the ring."""
        if not (max(0, self.rows - self.capacity) <= start <= end <= self.rows):
            raise ValueError(
                f"rows [{start}, {end}) are not in the memory "
                f"(holds [{max(0, self.rows - self.capacity)}, {self.rows}))"
            )
        slots = np.arange(start, end) % self.capacity
        return {name: getattr(self, name)[slots] for name in self.FIELDS}

    def import_rows(self, start: int, arrays: dict[str, np.ndarray]) -> None:
        """Write rows exported by ``export_rows`` back at their absolute positions."""
        n = len(arrays["obs"])
        base = self.rows == 0 and n == self.capacity  # a base chunk: the ring's whole content
        if start != self.rows and not base:
            raise ValueError(f"replay chunk starts at row {start}, expected {self.rows}")
        if set(arrays) != set(self.FIELDS) or any(len(arrays[f]) != n for f in self.FIELDS):
            raise ValueError("replay chunk has missing or ragged arrays")
        slots = np.arange(start, start + n) % self.capacity
        for name in self.FIELDS:
            getattr(self, name)[slots] = arrays[name]
        self.rows = start + n
        oldest = max(0, self.rows - self.capacity)
        held = np.arange(oldest, self.rows) % self.capacity
        self.transitions = int(self.is_transition[held].sum())
