"""Replay memory: windows at episode starts, capacity and wrap-around, snapshot chunks."""

import numpy as np
import pytest

from repro.agents.policy import History
from repro.agents.replay import ReplayMemory


def obs(episode, step):
    """An observation that encodes where it came from."""
    return np.array([episode, step, 0.0], dtype=np.float32)


def fill(mem, episode_lengths, terminal_last=True):
    for e, n in enumerate(episode_lengths):
        mem.start_episode(obs(e, 0))
        for t in range(n):
            mem.add(
                action=t % 5,
                reward=float(t),
                terminal=terminal_last and t == n - 1,
                next_obs=obs(e, t + 1),
            )


def test_history_is_padded_with_the_episode_first_observation():
    h = History(4, 3)
    h.reset(obs(0, 0))
    h.push(obs(0, 1))
    h.reset(obs(1, 0))
    w = h.window
    assert w.shape == (4, 3)
    # A new episode: all four slots are its first observation, nothing from episode 0.
    assert (w[:, 0] == 1).all() and (w[:, 1] == 0).all()
    h.push(obs(1, 1))
    h.push(obs(1, 2))
    assert h.window[:, 1].tolist() == [0, 0, 1, 2] and (h.window[:, 0] == 1).all()


def test_the_acting_window_equals_the_replayed_window_of_the_same_step():
    # The agent acts on History and learns on the replay's rebuilt windows: they must agree.
    mem = ReplayMemory(1000, 3, history=4)
    h = History(4, 3)
    windows = {}
    for e, n in enumerate([2, 6, 1, 5]):
        mem.start_episode(obs(e, 0))
        h.reset(obs(e, 0))
        for t in range(n):
            windows[(e, t)] = h.window.copy()
            mem.add(0, float(t), False, obs(e, t + 1))
            h.push(obs(e, t + 1))
    batch = mem.sample(400, np.random.default_rng(3))
    for w in batch.obs:
        e, t = int(w[-1, 0]), int(w[-1, 1])
        assert np.array_equal(w, windows[(e, t)])


def test_sampled_windows_never_cross_an_episode_start():
    mem = ReplayMemory(1000, 3, history=4)
    fill(mem, [1, 2, 7, 3, 10])
    rng = np.random.default_rng(0)
    o, a, r, term, o2 = mem.sample(512, rng)
    assert (o[:, :, 0] == o[:, -1:, 0]).all()  # one episode per window
    assert (o2[:, :, 0] == o[:, -1:, 0]).all()
    # steps inside a window are consecutive except for the padding at the start
    steps = o[:, :, 1]
    expected = np.maximum(steps[:, -1:] - np.arange(3, -1, -1), 0)
    assert (steps == expected).all()
    # next window = this window shifted by one step
    assert (o2[:, -1, 1] == o[:, -1, 1] + 1).all()
    assert (r == o[:, -1, 1]).all()  # reward t was stored with observation t
    # terminal only on the last transition of each episode
    lengths = {0: 1, 1: 2, 2: 7, 3: 3, 4: 10}
    ends = np.array([lengths[int(e)] - 1 for e in o[:, -1, 0]])
    assert (term == (o[:, -1, 1] == ends)).all()


def test_final_observation_is_stored_but_never_sampled_as_a_transition():
    mem = ReplayMemory(100, 3, history=1)
    fill(mem, [3])
    assert len(mem) == 3 and mem.rows == 4
    o, *_, o2 = mem.sample(1000, np.random.default_rng(1))
    assert o[:, 0, 1].max() == 2  # the final observation (step 3) is only a next state
    assert o2[:, 0, 1].max() == 3


def test_capacity_and_wrap_around():
    mem = ReplayMemory(capacity=20, obs_dim=3, history=4)
    fill(mem, [8] * 10)  # 90 rows through a ring of 20
    assert mem.rows == 90
    assert len(mem) <= 20
    held = [int(s) for s in range(70, 90)]
    assert len(mem) == sum(1 for r in held if (r % 9) != 8)  # rows that are transitions
    o, a, r, term, o2 = mem.sample(2000, np.random.default_rng(2))
    # Only the last 20 rows (episodes 7..9) can appear, and windows stay intact.
    assert o[:, :, 0].min() >= 7
    steps = o[:, :, 1]
    assert (steps == np.maximum(steps[:, -1:] - np.arange(3, -1, -1), 0)).all()
    first_row = 70  # row 70 is episode 7 step 7: its window reaches overwritten rows
    assert not ((o[:, -1, 0] == 7) & (o[:, -1, 1] < 3 + (first_row - 63) - 4)).any()


def test_export_import_round_trip_in_chunks():
    mem = ReplayMemory(50, 3, history=4)
    fill(mem, [5, 6])
    a = mem.export_rows(0, mem.rows)
    fill_more = ReplayMemory(50, 3, history=4)
    fill_more.import_rows(0, a)
    mem2_start = mem.rows
    mem.start_episode(obs(9, 0))
    mem.add(1, 1.0, True, obs(9, 1))
    fill_more.import_rows(mem2_start, mem.export_rows(mem2_start, mem.rows))
    for name in ReplayMemory.FIELDS:
        assert np.array_equal(getattr(mem, name), getattr(fill_more, name))
    assert len(fill_more) == len(mem) and fill_more.rows == mem.rows
    with pytest.raises(ValueError):
        fill_more.import_rows(3, a)  # not contiguous


def test_misuse_is_an_error():
    mem = ReplayMemory(10, 3, history=2)
    with pytest.raises(RuntimeError):
        mem.add(0, 0.0, False, obs(0, 1))
    with pytest.raises(RuntimeError):
        mem.sample(1, np.random.default_rng(0))
