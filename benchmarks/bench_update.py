"""One DQN gradient step, 5 seeds in lockstep: today's autograd update against the fused one
(closed-form backward + RMSprop in one function, compiled with inductor) and the opt-in flat
one (the fused step over one (2, S, P) buffer, RMSprop as one loop over (S, P), the GRU's rows
step-major), side by side.

Run: .venv/bin/python -m pytest benchmarks/bench_update.py --benchmark-enable -s
     (REPRO_BENCH_LEVERS=1 also times the levers tried: compile of the autograd path alone,
     cpp_wrapper off, tanh not decomposed, the fused step eager, a flat-buffer RMSprop, the
     flat step with the GRU's reference (window-major) rows)

The variants are timed interleaved in one process (rounds of ITERS calls each, variant after
variant), each on its own copy of the same networks and minibatch, and a figure is the
median over rounds, so load from other jobs on the machine hits them alike. Times are this
process's CPU time (``time.process_time``; torch runs one thread), not wall time: on a
shared machine a wall clock also counts the time the scheduler gave to other jobs. The first
call of a compiled variant (the compile, or a load from the inductor cache) is timed
separately.
"""

from __future__ import annotations

import copy
import os
import time

import numpy as np
import pytest
import torch

from benchmarks.conftest import NOTES, RESULTS
from repro.agents.networks import StackedQNetwork
from repro.agents.optim import StackedRMSprop
from repro.agents.update import (
    DQNUpdate,
    _clone_function,
    _flat_step_of,
    backend_info,
    compile_available,
    default_compile_options,
    td_targets,
)
from repro.config import METHODS

SEEDS = 5
ROUNDS, ITERS = 9, 20
LEVERS = os.environ.get("REPRO_BENCH_LEVERS") == "1"


def _setup(method: str, seeds: int = SEEDS):
    """Networks, optimizer and one minibatch as DQNAgent builds them."""
    cfg = METHODS[method]
    gens = [torch.Generator().manual_seed(k) for k in range(seeds)]
    online = StackedQNetwork(cfg.network, 26, 5, cfg.hidden, cfg.dropout, gens, cfg.history)
    target = copy.deepcopy(online).requires_grad_(False)
    opt = StackedRMSprop(online.parameters(), cfg.learning_rate, cfg.rmsprop_rho, cfg.rmsprop_eps)
    rng = np.random.default_rng(0)
    s, b, h = seeds, cfg.batch_size, cfg.history
    batch = (
        rng.random((s, b, h, 26), dtype=np.float32),
        rng.integers(0, 5, (s, b)),
        rng.standard_normal((s, b)).astype(np.float32),
        (rng.random((s, b)) < 0.1).astype(np.float32),
        rng.random((s, b, h, 26), dtype=np.float32),
    )
    masks = None
    if cfg.network == "mlp" and cfg.dropout > 0:
        keep = torch.rand((s, b, cfg.hidden), generator=gens[0]) >= cfg.dropout
        masks = keep.to(torch.float32) / (1.0 - cfg.dropout)
    return cfg, (online, target, opt), batch, np.ones(s, dtype=bool), masks


def _variant(method: str, backend: str, seeds: int = SEEDS, **kw):
    cfg, (online, target, opt), batch, active, masks = _setup(method, seeds)
    update = DQNUpdate(online, target, opt, cfg.gamma, backend, **kw)
    return lambda: update(*batch, active, masks)


def _flat_window_major(method: str):
    """Lever: the flat step with the reference forward (the GRU's window-major rows), so
    flat against this measures the step-major rows alone."""
    cfg, (online, target, opt), batch, active, masks = _setup(method)
    update = DQNUpdate(online, target, opt, cfg.gamma, "flat")
    arch = online.architecture
    step = _clone_function(_flat_step_of(arch.forward, arch.backward))
    options = default_compile_options("cpu")
    update._step = torch.compile(step, fullgraph=True, dynamic=False, options=options)
    return lambda: update(*batch, active, masks)


def _eager_fused(method: str):
    cfg, (online, target, opt), batch, active, masks = _setup(method)
    update = DQNUpdate(online, target, opt, cfg.gamma, "fused", compile=False)
    return lambda: update(*batch, active, masks)


def _compiled_autograd(method: str):
    """Lever: torch.compile of today's loss (forwards, targets, loss; AOTAutograd compiles
    the backward), RMSprop eager."""
    cfg, (online, target, opt), batch, active, masks = _setup(method)
    obs, action, reward, terminal, next_obs = (torch.from_numpy(x) for x in batch)
    active_t = torch.from_numpy(active)

    @torch.compile(backend="inductor", fullgraph=True, dynamic=False)
    def loss(obs, action, reward, terminal, next_obs, active_t, masks):
        with torch.no_grad():
            y = td_targets(reward, terminal, target(next_obs).max(dim=2).values, cfg.gamma)
        q_taken = online(obs, masks).gather(2, action[..., None])[..., 0]
        per_seed = ((q_taken - y) ** 2).mean(dim=1)
        return per_seed, (per_seed * active_t).sum()

    def step():
        per_seed, total = loss(obs, action, reward, terminal, next_obs, active_t, masks)
        opt.zero_grad()
        total.backward()
        opt.step(None)
        return per_seed.detach().numpy()

    return step


def _flat_rmsprop(method: str):
    """Lever: the RMSprop step alone, over one flat (S, P) buffer, against StackedRMSprop."""
    cfg, (online, _, opt), *_ = _setup(method)
    for p in online.parameters():
        p.grad = torch.randn_like(p)
    s = online.num_models
    flat_p = torch.cat([p.detach().reshape(s, -1) for p in online.parameters()], dim=1)
    flat_g = torch.cat([p.grad.reshape(s, -1) for p in online.parameters()], dim=1)
    flat_v = torch.zeros_like(flat_p)
    lr, rho, eps = opt.lr, opt.rho, opt.eps

    def flat_step():
        flat_v.mul_(rho).addcmul_(flat_g, flat_g, value=1.0 - rho)
        flat_p.addcdiv_(flat_g, flat_v.sqrt().add_(eps), value=-lr)

    return (lambda: opt.step(None)), flat_step


def compare(variants: dict, rounds: int = ROUNDS, iters: int = ITERS) -> dict[str, float]:
    """Median ms per call of each variant, timed interleaved; first calls timed apart."""
    torch.set_num_threads(1)
    first = {}
    for name, fn in variants.items():
        start = time.process_time()
        fn()
        first[name] = time.process_time() - start
        fn()
    times: dict[str, list[float]] = {name: [] for name in variants}
    for _ in range(rounds):
        for name, fn in variants.items():
            start = time.process_time()
            for _ in range(iters):
                fn()
            times[name].append((time.process_time() - start) / iters * 1e3)
    for name in variants:
        print(f"  {name:<34} {np.median(times[name]):7.3f} ms  (first call {first[name]:.1f} s)")
    return {name: float(np.median(t)) for name, t in times.items()}


FAST_PATHS = ("fused", "flat")  # the update paths that compete for the fastest


def _speedup(method: str) -> tuple[float, dict]:
    variants = {"autograd": _variant(method, "autograd")}
    variants.update({path: _variant(method, path) for path in FAST_PATHS})
    if LEVERS:
        variants["fused eager"] = _eager_fused(method)
        if compile_available():
            opts = {"cpp.use_decompose_tanh": True}
            variants["fused, no cpp_wrapper"] = _variant(method, "fused", compile_options=opts)
            opts = {"cpp_wrapper": True}
            variants["fused, tanh not decomposed"] = _variant(method, "fused", compile_options=opts)
            variants["autograd path compiled"] = _compiled_autograd(method)
            if METHODS[method].network == "gru":
                variants["flat, window-major rows"] = _flat_window_major(method)
    print(f"\n{method}, {SEEDS} seeds, {backend_info('fused')}, {backend_info('flat')}:")
    ms = compare(variants)
    fastest = min(FAST_PATHS, key=ms.__getitem__)
    return ms["autograd"] / ms[fastest], ms


@pytest.mark.parametrize("method", ["dqn_gru", "dqn"])
def test_update_speedup(benchmark, method):
    ratio, ms = benchmark.pedantic(_speedup, args=(method,), rounds=1, iterations=1)
    for path in ("autograd", *FAST_PATHS):
        RESULTS[f"update {method}, 5 seeds, {path} (updates)"] = 1e3 / ms[path]
    kind = "gru" if method == "dqn_gru" else "mlp"
    fastest = min(FAST_PATHS, key=ms.__getitem__)
    line = f"{kind} update speedup vs autograd reference ({SEEDS} seeds): {ratio:.2f}x"
    NOTES.append(line)
    print(line, f"(fastest path: {fastest})")
    for name, value in ms.items():
        if name != "autograd":
            NOTES.append(f"  {kind} update '{name}': {ms['autograd'] / value:.2f}x vs autograd")


@pytest.mark.skipif(not LEVERS, reason="REPRO_BENCH_LEVERS=1 times the levers")
@pytest.mark.parametrize("method", ["dqn", "dqn_gru"])
def test_flat_buffer_rmsprop_alone(method):
    per_tensor, flat = _flat_rmsprop(method)
    print(f"\nRMSprop step alone, {method}, {SEEDS} seeds:")
    ms = compare({"StackedRMSprop (per tensor)": per_tensor, "flat (S, P) buffer": flat})
    ratio = ms["StackedRMSprop (per tensor)"] / ms["flat (S, P) buffer"]
    NOTES.append(f"  {method} flat-buffer RMSprop alone: {ratio:.2f}x vs per-tensor")
