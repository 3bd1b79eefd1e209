"""One DQN gradient step: the autograd reference (today's DQNAgent.learn, bit for bit) and the
fused step (closed-form backward + RMSprop): gradients, optimizer, masking, non-finite losses,
select, the compiled path (against eager, and byte-identical across processes), CUDA."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from repro.agents.networks import StackedQNetwork
from repro.agents.optim import StackedRMSprop
from repro.agents.update import DQNUpdate, _rmsprop, backend_info, compile_available, td_targets

OBS, ACTIONS, HIDDEN, BATCH = 26, 5, 64, 32
ROOT = Path(__file__).resolve().parents[1]


def _nets(network: str, seeds: int, device: str = "cpu", perturb: bool = True, history: int = 1):
    """Online, target (different from online, as after some training) and optimizer."""
    gens = [torch.Generator().manual_seed(10 + k) for k in range(seeds)]
    online = StackedQNetwork(network, OBS, ACTIONS, HIDDEN, 0.2, gens, history)
    target = copy.deepcopy(online).requires_grad_(False)
    if perturb:  # non-zero biases and a target that lags: every term of the gradient is live
        g = torch.Generator().manual_seed(99)
        with torch.no_grad():
            for net in (online, target):
                for p in net.parameters():
                    p.add_(0.05 * torch.randn(p.shape, generator=g))
    optimizer = StackedRMSprop(online.parameters(), 2.5e-4, 0.9, 1e-6)
    return online.to(device), target.to(device), optimizer


def _batch(seeds: int, history: int, seed: int = 0, batch: int = BATCH):
    rng = np.random.default_rng(seed)
    return (
        rng.random((seeds, batch, history, OBS), dtype=np.float32),
        rng.integers(0, ACTIONS, (seeds, batch)),
        rng.standard_normal((seeds, batch)).astype(np.float32),
        (rng.random((seeds, batch)) < 0.25).astype(np.float32),  # some collisions
        rng.random((seeds, batch, history, OBS), dtype=np.float32),
    )


def _masks(seeds: int, batch: int = BATCH, p: float = 0.2):
    g = torch.Generator().manual_seed(5)
    return (torch.rand((seeds, batch, HIDDEN), generator=g) >= p).to(torch.float32) / (1 - p)


def _state(online, optimizer):
    return [p.detach().clone() for p in online.parameters()] + [
        v.clone() for v in optimizer.square_avg
    ]


def _todays_learn(online, target, optimizer, gamma, batch, ready, masks):
    """DQNAgent.learn's update as it was before DQNUpdate (a verbatim copy, the reference)."""
    obs, action, reward, terminal, next_obs = batch
    obs_t, next_t = torch.from_numpy(obs), torch.from_numpy(next_obs)
    with torch.no_grad():
        next_q = target(next_t).max(dim=2).values
        y = td_targets(torch.from_numpy(reward), torch.from_numpy(terminal), next_q, gamma)
    q = online(obs_t, masks)
    q_taken = q.gather(2, torch.from_numpy(action)[..., None])[..., 0]
    per_seed = ((q_taken - y) ** 2).mean(dim=1)
    active = torch.from_numpy(ready)
    optimizer.zero_grad()
    (per_seed * active).sum().backward()
    losses_now = per_seed.detach().cpu().numpy()
    bad = ready & ~np.isfinite(losses_now)
    if bad.any():
        ready = ready & ~bad
        active = torch.from_numpy(ready)
    optimizer.step(None if ready.all() else active)
    return losses_now


CASES = [  # network, seeds, history, dropout masks
    ("mlp", 1, 1, False),
    ("mlp", 3, 1, False),
    ("mlp", 3, 1, True),
    ("mlp", 3, 4, False),  # dqn_stack: the window's 4 observations concatenated (104 inputs)
    ("gru", 1, 4, False),
    ("gru", 3, 4, False),
    ("gru", 1, 1, False),
    ("gru", 3, 1, False),
]


@pytest.mark.parametrize("backend", ["fused", "flat"])  # flat: the GRU's rows step-major
@pytest.mark.parametrize("network, seeds, history, dropout", CASES)
def test_fused_and_flat_gradients_match_autograd(network, seeds, history, dropout, backend):
    online, target, optimizer = _nets(network, seeds, history=history)
    batch = _batch(seeds, history)
    active = np.ones(seeds, dtype=bool)
    active[1:2] = False  # with 3 seeds one sits out: its gradient is zero in both
    masks = _masks(seeds) if dropout else None
    ref = DQNUpdate(online, target, optimizer, 0.99, "autograd")
    other = DQNUpdate(online, target, optimizer, 0.99, backend, compile=False)
    loss_ref, g_ref = ref.gradients(*batch, active, masks)
    loss_other, g_other = other.gradients(*batch, active, masks)
    torch.testing.assert_close(loss_other, loss_ref, rtol=1e-6, atol=0)
    expected = set(online.names) - ({"w_hh"} if network == "gru" and history == 1 else set())
    assert set(g_ref) == set(g_other) == expected
    for name in expected:
        scale = g_ref[name].abs().max().item()
        assert scale > 0 or not active.all(), name
        err = (g_other[name] - g_ref[name]).abs().max().item()
        assert err <= 1e-5 * scale, f"{name}: max error {err:.3g}, scale {scale:.3g}"


def test_fused_rmsprop_matches_stacked_rmsprop_with_a_mask():
    online, _, optimizer = _nets("gru", 4)
    g = torch.Generator().manual_seed(1)
    grads = {n: torch.randn(p.shape, generator=g) for n, p in online.named_parameters()}
    with torch.no_grad():  # non-zero squared averages, as after some steps
        for v in optimizer.square_avg:
            v.copy_(torch.rand(v.shape, generator=g))
    other = copy.deepcopy(online)
    other_opt = StackedRMSprop(other.parameters(), optimizer.lr, optimizer.rho, optimizer.eps)
    other_opt.square_avg = [v.clone() for v in optimizer.square_avg]
    before = _state(online, optimizer)
    active = torch.tensor([True, False, True, False])
    for p in online.parameters():
        p.grad = grads[[n for n, q in online.named_parameters() if q is p][0]].clone()
    optimizer.step(active)
    params = [p.detach() for p in other.parameters()]
    with torch.no_grad():
        _rmsprop(other.names, params, other_opt.square_avg, grads, active, 2.5e-4, 0.9, 1e-6)
    after_ref, after = _state(online, optimizer), _state(other, other_opt)
    for b, r, f in zip(before, after_ref, after, strict=True):
        assert torch.equal(f[~active], b[~active])  # sitting out: untouched, bit for bit
        assert torch.equal(r[~active], b[~active])
        torch.testing.assert_close(f[active], r[active], rtol=1e-6, atol=1e-9)
        assert not torch.equal(f[active], b[active])


@pytest.mark.parametrize("network, history", [("mlp", 1), ("gru", 4)])
def test_autograd_backend_reproduces_todays_learn_bit_for_bit(network, history):
    seeds = 3
    nets_ref, nets = _nets(network, seeds), _nets(network, seeds)
    update = DQNUpdate(*nets, gamma=0.99, backend="autograd")
    for step, ready in enumerate(([True, False, True], [True, True, True], [False, True, True])):
        ready = np.array(ready)
        batch = _batch(seeds, history, seed=step)
        masks = _masks(seeds) if network == "mlp" else None
        expected = _todays_learn(*nets_ref, 0.99, batch, ready, masks)
        got = update(*batch, ready, masks)
        assert got.dtype == np.float32 and np.array_equal(got, expected)
    for a, b in zip(_state(nets_ref[0], nets_ref[2]), _state(nets[0], nets[2]), strict=True):
        assert torch.equal(a, b)


@pytest.mark.parametrize("method", ["dqn", "dqn_gru"])
def test_autograd_backend_steps_a_dqnagent_like_its_learn(method):
    """Same minibatches and dropout masks: DQNUpdate('autograd') on a copy of the agent
    ends bit-identical to DQNAgent.learn (one seed not ready yet, so masked steps too)."""
    from repro.agents.dqn import DQNAgent
    from repro.config import METHODS

    cfg = METHODS[method]
    agent = DQNAgent(cfg, [0, 1, 2], OBS, ACTIONS)
    rng = np.random.default_rng(0)
    for k in range(3):
        agent.begin_episode(k, rng.random(OBS, dtype=np.float32))
        for _ in range(cfg.learning_starts + (-2 if k == 1 else 5)):  # seed 1: not ready
            agent.observe(k, int(rng.integers(5)), float(rng.random()), False, rng.random(OBS))
    twin = copy.deepcopy(agent)
    update = DQNUpdate(twin.online, twin.target, twin.optimizer, cfg.gamma, "autograd")
    s, b, h = 3, cfg.batch_size, cfg.history
    for _ in range(3):
        expected = agent.learn()
        ready = np.array([len(r) >= cfg.learning_starts for r in twin.replays])
        obs = np.zeros((s, b, h, OBS), dtype=np.float32)
        next_obs = np.zeros_like(obs)
        action = np.zeros((s, b), dtype=np.int64)
        reward = np.zeros((s, b), dtype=np.float32)
        terminal = np.zeros((s, b), dtype=np.float32)
        for k in np.flatnonzero(ready):
            obs[k], action[k], reward[k], terminal[k], next_obs[k] = twin.replays[k].sample(
                b, twin.rngs[k]
            )
        masks = twin._dropout_masks(b, ready)
        got = update(obs, action, reward, terminal, next_obs, ready, masks)
        assert np.array_equal(got[ready], expected[ready].astype(np.float32))
        assert not ready.all()
    for a, t in zip(
        _state(agent.online, agent.optimizer), _state(twin.online, twin.optimizer), strict=True
    ):
        assert torch.equal(a, t)


@pytest.mark.parametrize("backend", ["autograd", "fused"])
@pytest.mark.parametrize("network, history", [("mlp", 1), ("gru", 4)])
def test_inactive_and_non_finite_seeds_take_no_step(backend, network, history):
    online, target, optimizer = _nets(network, 3)
    update = DQNUpdate(online, target, optimizer, 0.99, backend, compile=False)
    obs, action, reward, terminal, next_obs = _batch(3, history)
    reward[2, 5] = np.nan  # seed 2's loss is NaN: it must not step
    before = _state(online, optimizer)
    losses = update(obs, action, reward, terminal, next_obs, np.array([True, False, True]))
    assert np.isfinite(losses[:2]).all() and np.isnan(losses[2])
    for b, a in zip(before, _state(online, optimizer), strict=True):
        assert torch.equal(a[1:], b[1:])  # seed 1 inactive, seed 2 non-finite
        assert not torch.equal(a[0], b[0])


@pytest.mark.parametrize("backend", ["autograd", "fused"])
def test_select_keeps_those_seeds_networks_and_optimizer_state(backend):
    online, target, optimizer = _nets("gru", 3)
    update = DQNUpdate(online, target, optimizer, 0.99, backend, compile=False)
    update(*_batch(3, 4), np.ones(3, dtype=bool))  # non-zero squared averages
    old = copy.deepcopy((online, target, optimizer.square_avg))
    update.select([2, 0])
    assert online.num_models == target.num_models == 2
    assert not any(p.requires_grad for p in target.parameters())
    for name in online.names:
        assert torch.equal(getattr(online, name), getattr(old[0], name)[[2, 0]])
        assert torch.equal(getattr(target, name), getattr(old[1], name)[[2, 0]])
    assert all(torch.equal(v, w[[2, 0]]) for v, w in zip(optimizer.square_avg, old[2], strict=True))
    assert all(a is b for a, b in zip(optimizer.params, online.parameters(), strict=True))
    losses = update(*_batch(2, 4, seed=3), np.ones(2, dtype=bool))
    assert np.isfinite(losses).all()


def test_backend_info_names_the_path():
    assert backend_info("autograd").startswith("autograd torch " + torch.__version__)
    info = backend_info("fused")
    assert info.startswith("fused-compiled" if compile_available() else "fused-eager")
    with pytest.raises(ValueError):
        DQNUpdate(*_nets("mlp", 1), gamma=0.99, backend="jax")
    auto = DQNUpdate(*_nets("mlp", 1), gamma=0.99, backend="auto")
    assert auto.backend == ("fused" if compile_available() else "autograd")
    assert auto.info == backend_info("auto")


_COMPILED_SCRIPT = r"""
import copy, hashlib, json, sys
import numpy as np, torch
sys.path.insert(0, sys.argv[1])
import tests.test_update as t
from repro.agents.update import DQNUpdate
torch.set_num_threads(1)
out = {}
for network, history in (("mlp", 1), ("gru", 4)):
    nets, eager_nets = t._nets(network, 2), t._nets(network, 2)
    update = DQNUpdate(*nets, gamma=0.99, backend="fused", compile=True)
    eager = DQNUpdate(*eager_nets, gamma=0.99, backend="fused", compile=False)
    digest, losses, worst = hashlib.sha256(), [], 0.0
    for step in range(3):
        active = np.array([True, step != 1])
        batch = t._batch(2, history, seed=step)
        masks = t._masks(2) if network == "mlp" else None
        before = t._state(nets[0], nets[2])
        got = update(*batch, active, masks)
        eager(*batch, active, masks)
        after = t._state(nets[0], nets[2])
        if step == 1:
            assert all(torch.equal(a[1], b[1]) for a, b in zip(after, before)), "inactive moved"
        losses.append(got.tolist())
        for x in after:
            digest.update(x.numpy().tobytes())
    for a, b in zip(t._state(nets[0], nets[2]), t._state(eager_nets[0], eager_nets[2])):
        worst = max(worst, ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item())
    out[network] = {"hash": digest.hexdigest(), "losses": losses, "vs_eager": worst}
print(json.dumps(out))
"""


def _run_compiled_twice() -> tuple[dict, dict]:
    """The compiled script in two processes at once (each compiles, or loads the cache)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), REPRO_COMPILE="1")
    cmd = [sys.executable, "-c", _COMPILED_SCRIPT, str(ROOT)]
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        for _ in range(2)
    ]
    results = []
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-3000:]
        results.append(json.loads(out.strip().splitlines()[-1]))
    return results[0], results[1]


@pytest.mark.skipif(not compile_available(), reason="no C++ compiler for inductor")
def test_compiled_step_matches_eager_and_is_byte_identical_across_processes():
    first, second = _run_compiled_twice()
    for network in ("mlp", "gru"):
        assert first[network]["hash"] == second[network]["hash"], network
        assert first[network]["losses"] == second[network]["losses"]
        assert first[network]["vs_eager"] < 1e-5, (network, first[network]["vs_eager"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
@pytest.mark.parametrize("backend", ["autograd", "fused"])
@pytest.mark.parametrize("network, history", [("mlp", 1), ("gru", 4)])
def test_runs_on_cuda_like_on_cpu(backend, network, history):
    cpu, gpu = _nets(network, 2), _nets(network, 2, device="cuda")
    gpu = (gpu[0], gpu[1], StackedRMSprop(gpu[0].parameters(), 2.5e-4, 0.9, 1e-6))
    batch = _batch(2, history)
    masks = _masks(2) if network == "mlp" else None
    active = np.array([True, False])
    loss_cpu = DQNUpdate(*cpu, gamma=0.99, backend=backend)(*batch, active, masks)
    update = DQNUpdate(*gpu, gamma=0.99, backend=backend)
    loss_gpu = update(*batch, active, None if masks is None else masks.cuda())
    np.testing.assert_allclose(loss_gpu, loss_cpu, rtol=1e-4)
    for a, b in zip(_state(gpu[0], gpu[2]), _state(cpu[0], cpu[2]), strict=True):
        torch.testing.assert_close(a.cpu(), b, rtol=1e-4, atol=1e-6)
