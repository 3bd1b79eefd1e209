"""The opt-in 'flat' update path against the autograd reference, one update at a time.

For every method (the paper's and the ablations), an agent collects real transitions in the
navigation env and takes some reference steps, so that the target lags the online network
and the squared averages are live; then one minibatch from its replay (with its dropout
masks) goes through both paths from the same state. Stated tolerance, per parameter tensor:
the gradients within GRAD_RTOL of the tensor's largest reference gradient; after the step,
the parameters within STEP_RTOL of the largest change the reference step made to that
tensor, and the squared averages within GRAD_RTOL (relative, they are squares of gradients).
A seed that sits out is untouched bit for bit on both paths.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch

from repro import env as nav
from repro.agents.dqn import DQNAgent
from repro.agents.update import DQNUpdate, FlatBuffers, compile_available
from repro.config import METHODS

GRAD_RTOL = 1e-5  # float32 sums in another order: a few ulps of the largest term
STEP_RTOL = 1e-3  # RMSprop divides by sqrt(v): a gradient's rounding moves its step a little
SEEDS = [0, 1, 2]
WARM_STEPS = 20  # reference updates before the compared one


def _agent(method: str, backend: str = "autograd") -> DQNAgent:
    """An agent of ``method`` whose replays hold real transitions (random actions in the
    stage-2 env of the ROS-Gazebo loop, collisions included) and that took WARM_STEPS
    reference updates."""
    # a small replay: the update does not depend on the capacity, and copies stay cheap
    cfg = dataclasses.replace(METHODS[method], replay_capacity=2000)
    agent = DQNAgent(cfg, SEEDS, nav.OBS_DIM, nav.NUM_ACTIONS, update_backend=backend)
    rng = np.random.default_rng(7)
    for k, seed in enumerate(SEEDS):
        env = nav.load(2, seed=seed, profile="ros_gazebo")
        agent.begin_episode(k, nav.flatten_observation(env.reset().observation))
        for _ in range(cfg.learning_starts + 40):
            a = int(rng.integers(nav.NUM_ACTIONS))
            ts = env.step(a)
            terminal = ts.last() and ts.discount == 0.0
            agent.observe(k, a, ts.reward, terminal, nav.flatten_observation(ts.observation))
            if ts.last():
                agent.begin_episode(k, nav.flatten_observation(env.reset().observation))
    for _ in range(WARM_STEPS):
        agent.learn()
    return agent


def _minibatch(agent: DQNAgent, ready: np.ndarray):
    cfg = agent.config
    s, b, h = len(agent.seeds), cfg.batch_size, cfg.history
    obs = np.zeros((s, b, h, nav.OBS_DIM), dtype=np.float32)
    next_obs = np.zeros_like(obs)
    action = np.zeros((s, b), dtype=np.int64)
    reward = np.zeros((s, b), dtype=np.float32)
    terminal = np.zeros((s, b), dtype=np.float32)
    for k in range(s):
        batch = agent.replays[k].sample(b, agent.rngs[k])
        obs[k], action[k], reward[k] = batch.obs, batch.action, batch.reward
        terminal[k], next_obs[k] = batch.terminal, batch.next_obs
    assert terminal.any(), "the minibatch should hold a collision"
    return (obs, action, reward, terminal, next_obs), agent._dropout_masks(b, ready)


def _state(online, optimizer) -> dict[str, torch.Tensor]:
    out = {n: p.detach().clone() for n, p in online.named_parameters()}
    names = online.names
    out.update({f"sq:{n}": v.clone() for n, v in zip(names, optimizer.square_avg, strict=True)})
    return out


def _one_update(method: str, compiled: bool):
    agent = _agent(method)
    ready = np.array([True, False, True])  # one seed sits out
    batch, masks = _minibatch(agent, ready)
    nets = copy.deepcopy((agent.online, agent.target, agent.optimizer))  # one state, twice
    ref = agent.update
    new = DQNUpdate(*nets, agent.config.gamma, "flat", compile=compiled)
    loss_ref, g_ref = ref.gradients(*batch, ready, masks)
    loss_new, g_new = new.gradients(*batch, ready, masks)
    before = _state(agent.online, agent.optimizer)
    ref(*batch, ready, masks)
    new(*batch, ready, masks)
    after_ref, after_new = _state(agent.online, agent.optimizer), _state(nets[0], nets[2])
    return (loss_ref, g_ref, before, after_ref), (loss_new, g_new, after_new), ready


def _assert_equivalent(ref, new, ready):
    loss_ref, g_ref, before, after_ref = ref
    loss_new, g_new, after_new = new
    torch.testing.assert_close(loss_new, loss_ref, rtol=1e-5, atol=0)
    assert set(g_new) == set(g_ref)
    for name, g in g_ref.items():
        scale = g.abs().max().item()
        assert scale > 0, name
        err = (g_new[name] - g).abs().max().item()
        assert err <= GRAD_RTOL * scale, f"gradient {name}: {err:.3g} vs scale {scale:.3g}"
    for name, value in after_ref.items():
        moved = (value - before[name])[ready].abs().max().item()
        assert moved > 0, name
        err = (after_new[name] - value).abs().max().item()
        tol = GRAD_RTOL * value.abs().max().item() if name.startswith("sq:") else STEP_RTOL * moved
        assert err <= tol, f"{name} after the step: {err:.3g} vs tolerance {tol:.3g}"
        sat_out = ~ready
        assert torch.equal(after_new[name][sat_out], before[name][sat_out]), name


@pytest.mark.parametrize("method", list(METHODS))
def test_flat_update_matches_autograd_on_real_batches(method):
    ref, new, ready = _one_update(method, compiled=False)
    _assert_equivalent(ref, new, ready)


@pytest.mark.skipif(not compile_available(), reason="no C++ compiler for inductor")
@pytest.mark.parametrize("method", ["dqn", "dqn_gru"])
def test_compiled_flat_update_matches_autograd_on_real_batches(method):
    ref, new, ready = _one_update(method, compiled=True)
    _assert_equivalent(ref, new, ready)


def test_flat_buffers_see_in_place_changes_and_survive_select(monkeypatch):
    """Target syncs, checkpoint and snapshot loads write through the networks and the
    optimizer in place: the flat step must see them; after select the buffers are rebuilt."""
    monkeypatch.setenv("REPRO_COMPILE", "0")  # the buffers, not the compiler, are tested here
    agent = _agent("dqn_gru", backend="flat")
    flat = agent.update.flat
    assert isinstance(flat, FlatBuffers)
    agent.target.copy_from(agent.online, [1])
    for (name, o, shape), p in zip(flat.layout, agent.online.parameters(), strict=True):
        n = int(np.prod(shape))
        assert torch.equal(flat.buf[0, :, o : o + n].reshape(p.shape), p)
        assert torch.equal(flat.buf[1, 1, o : o + n].reshape(shape), getattr(agent.target, name)[1])
    state = agent.seed_state(0)
    agent.load_seed_state(2, {**state, "seed": agent.seeds[2]})
    assert torch.equal(flat.buf[:, 2], flat.buf[:, 0]) and torch.equal(flat.sq[2], flat.sq[0])
    buf, sq = flat.buf.clone(), flat.sq.clone()
    agent.drop([0])
    flat = agent.update.flat
    assert torch.equal(flat.buf, buf[:, [1, 2]]) and torch.equal(flat.sq, sq[[1, 2]])
    losses = agent.learn()
    assert np.isfinite(losses).all()
    assert not torch.equal(flat.buf[0, 0], flat.buf[1, 0])  # the step moved the online half
    rows = torch.cat([p.reshape(2, -1) for p in agent.online.parameters()], 1)
    assert torch.equal(flat.buf[0], rows)
    agent.drop([0, 1])  # every seed has finished: the end of every training run
    assert agent.update.flat.buf.shape[:2] == (2, 0)


def test_flat_is_opt_in():
    from repro.agents.update import backend_info

    assert "flat" not in backend_info("auto")
    assert backend_info("flat").startswith("flat-")
    # The first flat step computed other bits and recorded 'flat-compiled' / 'flat-eager':
    # its snapshots must not resume under this one (a resume compares the recorded paths).
    assert not backend_info("flat").startswith(("flat-compiled", "flat-eager"))


def test_the_cli_offers_every_update_path():
    """`--update` lists the paths by hand (the CLI starts without torch): they must be
    repro.agents.update.BACKENDS, flat included."""
    from repro.__main__ import build_parser
    from repro.agents.update import BACKENDS

    parser = build_parser()
    sub = parser._subparsers._group_actions[0].choices["train"]
    (update,) = [a for a in sub._actions if "--update" in a.option_strings]
    assert tuple(update.choices) == BACKENDS
