"""One DQN gradient step (Algorithm 1, lines 12-14) for S stacked seeds, three ways.

``autograd``: the reference. Target forward, TD targets, online forward (with the caller's
dropout masks), the taken actions' Q, per-seed MSE, ``backward()`` of the sum of the active
seeds' losses, and a masked ``StackedRMSprop`` step. This is the code ``DQNAgent.learn`` ran
before, unchanged, so its results are bit-identical to earlier runs.

``fused``: the same step as one function: both forwards, the TD target, the loss, a
closed-form backward through the MLP or through the H-step GRU window (batched ``bmm``), and
the masked RMSprop update. Without autograd's graph and per-op dispatch it is a few dozen
batched kernels; compiled with ``torch.compile`` (inductor, C++ wrapper) where a C++
compiler exists, it is a handful of fused loops around the matrix products. Gradients equal
autograd's to float32 rounding (tested to 1e-5 relative), not bit for bit: products are
summed in another order. ``backend_info`` names the path, for the run manifests.

``flat`` (opt-in only, ``--update flat``; ``auto`` never picks it, so the committed grids
keep their path): the fused step over flat buffers (``FlatBuffers``). The online and target
parameters are views of one (2, S, P) buffer and the squared averages of one (S, P) buffer,
so RMSprop is one elementwise loop over (S, P) instead of one per tensor; the GRU's forward
and backward take each window step's B rows as one block (``networks._gru_forward``
``time_major``), so the gate loops and the backward read and write whole blocks and the
recurrent gradients are summed step by step instead of from a concatenated copy. Rounds
differently again (sums in another order): tested against autograd at the level of one
update on real batches of every method (tests/test_update_flat.py: gradients within 1e-5
of each tensor's largest, parameters after the step within 1e-3 of the step's largest
change). Its manifests say 'flat-r2-...' (``FLAT_REVISION``).

All backends: a seed with ``active`` False, or whose loss is not finite, takes no step
(parameters and squared-gradient averages untouched, bit for bit); its loss is still
returned (the caller reports and stops non-finite seeds). Seeds never mix.

Measured (benchmarks/bench_update.py, 5 seeds, 2-core shared machine; docs/speed.md): the
GRU step is 1.59x the autograd one fused and 1.64x flat (its matrix products run near this
CPU's peak; the gates' exp/divide are most of the rest), the MLP's 1.90x and 2.15x; eager
the fused step is 0.86-0.88x, so 'auto' takes it only where it compiles.

Compilation: once per process and network kind (and once more for each new number of seeds
S after ``select``); inductor's on-disk cache lives in ``$TORCHINDUCTOR_CACHE_DIR``, default
``~/.cache/repro/inductor``, so a warm start costs seconds. ``REPRO_COMPILE=0`` runs the
fused function eagerly (same numbers as the compiled one to rounding, not bit for bit).
"""

from __future__ import annotations

import math
import os
import shutil

import numpy as np
import torch

from repro import layout
from repro.agents.networks import StackedQNetwork, architecture, bmm_affine
from repro.agents.optim import StackedRMSprop

# auto: fused where it compiles, else autograd (the path of the committed grids). flat: opt-in
# only, never picked by auto (see the module docstring).
BACKENDS = ("autograd", "fused", "flat", "auto")


def td_targets(
    reward: torch.Tensor, terminal: torch.Tensor, next_q_max: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Algorithm 1 line 13: y = r for a terminal next state, else r + gamma max_a' Q'(s', a').

    ``terminal`` is 1 only for a collision; a time-limit truncation is 0 and bootstraps.
    """
    return reward + gamma * (1.0 - terminal) * next_q_max


# -- compilation switches -------------------------------------------------------------------
def _cpp_wrapper() -> bool:
    return os.environ.get("REPRO_CPP_WRAPPER", "1") != "0"


def compile_available(device: torch.device | str = "cpu") -> bool:
    """Whether the fused step is compiled: REPRO_COMPILE is not 0 and inductor can build
    code for ``device`` (a C++ compiler on CPU, triton on CUDA)."""
    if os.environ.get("REPRO_COMPILE", "1") == "0":
        return False
    if torch.device(device).type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError:
            return False
        return True
    return any(shutil.which(c) for c in (os.environ.get("CXX", "g++"), "g++", "c++", "clang++"))


def backend_info(backend: str = "fused", device: torch.device | str = "cpu") -> str:
    """The numeric path, e.g. 'fused-compiled (inductor, cpp_wrapper) torch 2.13.0+cpu'."""
    backend = _resolve(backend, device)
    compiled = backend in ("fused", "flat") and compile_available(device)
    return _describe(backend, compiled, None, device)


def _resolve(backend: str, device) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":  # the fused step pays only compiled (eager it is ~0.8x autograd)
        return "fused" if compile_available(device) else "autograd"
    return backend


FLAT_REVISION = 2
"""What the flat step computes, in its recorded name ('flat-r2-...'): 1 (named 'flat-...') one
forward over both networks and the GRU's rows window-major; 2 two forwards and the GRU's rows
step-major. A resume under another revision is refused, as under another path."""


def _describe(backend: str, compiled: bool, options: dict | None, device) -> str:
    device_type = torch.device(device).type
    if backend in ("fused", "flat"):
        if backend == "flat":
            backend = f"flat-r{FLAT_REVISION}"
        if compiled:
            options = default_compile_options(device_type) if options is None else options
            extra = "".join(f", {k}" for k, v in sorted(options.items()) if v is True)
            backend = f"{backend}-compiled (inductor{extra})"
        else:
            backend = f"{backend}-eager"
    return f"{backend} torch {torch.__version__} {device_type}"


def _inductor_cache() -> None:
    if "TORCHINDUCTOR_CACHE_DIR" not in os.environ:
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(layout.cache_dir() / "inductor")


_COMPILED: dict[tuple, object] = {}


def default_compile_options(device_type: str = "cpu") -> dict:
    """Inductor options of the fused step (measured in benchmarks/bench_update.py)."""
    if device_type != "cpu":
        return {}
    options = {"cpp.use_decompose_tanh": True}  # tanh via exp: faster than Sleef's tanh
    if _cpp_wrapper():
        options["cpp_wrapper"] = True
    return options


def _step_function(backend: str, network: str):
    """The fused (or flat) step of the network kind (``networks.architecture``: an unknown
    kind is an error here, never another kind's step)."""
    arch = architecture(network)
    if backend == "flat":
        return _flat_step_of(arch.flat_forward, arch.backward)
    return _fused_step_of(arch.forward, arch.backward)


def _compiled_step(network: str, device_type: str, options: dict | None = None, backend="fused"):
    """The fused (or flat) step compiled once per process (per backend, network kind, device
    type, options)."""
    options = default_compile_options(device_type) if options is None else dict(options)
    key = (backend, network, device_type, tuple(sorted(options.items())))
    if key not in _COMPILED:
        _inductor_cache()
        fn = _step_function(backend, network)
        # A fresh function object per key: dynamo caches compiled code per code object.
        _COMPILED[key] = torch.compile(
            _clone_function(fn), backend="inductor", fullgraph=True, dynamic=False, options=options
        )
    return _COMPILED[key]


def _clone_function(fn):
    import types

    return types.FunctionType(
        fn.__code__.replace(), fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__
    )


# -- the fused step: both forwards, the loss, the closed-form backward, RMSprop ---------------
def _loss_and_dq(q, next_q, action, reward, terminal, active, gamma):
    """Per-seed MSE (S,) and its gradient w.r.t. Q (S, B, A) for the sum over active seeds."""
    y = td_targets(reward, terminal, next_q.max(dim=2).values, gamma)
    q_taken = q.gather(2, action[..., None])[..., 0]
    diff = q_taken - y
    per_seed = (diff**2).mean(dim=1)
    coef = torch.where(active, 2.0 / diff.shape[1], 0.0)[:, None]
    taken = torch.arange(q.shape[2], device=q.device) == action[..., None]
    dq = torch.where(taken, (coef * diff)[..., None], 0.0)
    return per_seed, dq


def _grads(forward, backward, names, params, tparams, obs, action, reward, terminal, next_obs,
           active, masks, gamma):  # fmt: skip
    """Per-seed losses and the online parameters' gradients: the target's forward, the
    online's (with the dropout masks), the loss and the architecture's closed-form backward."""
    p, t = dict(zip(names, params, strict=True)), dict(zip(names, tparams, strict=True))
    next_q, _ = forward(t, next_obs, None, bmm_affine)
    q, saved = forward(p, obs, masks, bmm_affine)
    per_seed, dq = _loss_and_dq(q, next_q, action, reward, terminal, active, gamma)
    return per_seed, backward(p, saved, dq, masks)


def _rmsprop(names, params, square_avg, grads: dict, step, lr, rho, eps) -> None:
    """StackedRMSprop's formula, in place, only where ``step`` (S,) is True."""
    for name, p, v in zip(names, params, square_avg, strict=True):
        g = grads.get(name)
        if g is None:  # unused parameter (w_hh with H = 1): no gradient, no step (as torch)
            continue
        m = step.view(-1, *([1] * (p.dim() - 1)))
        v_new = v * rho + ((1.0 - rho) * g) * g
        p_new = p + ((-lr) * g) / (torch.sqrt(v_new) + eps)
        v.copy_(torch.where(m, v_new, v))
        p.copy_(torch.where(m, p_new, p))


def _fused_step_of(forward, backward):
    """The fused step of one architecture: ``_grads``, then RMSprop where the seed is active
    and its loss finite (one function, so that it compiles as one graph)."""

    def fused_step(names, params, sq, tparams, obs, action, reward, terminal, next_obs, active,
                   masks, gamma, lr, rho, eps):  # fmt: skip
        per_seed, grads = _grads(forward, backward, names, params, tparams, obs, action, reward,
                                 terminal, next_obs, active, masks, gamma)  # fmt: skip
        _rmsprop(names, params, sq, grads, active & torch.isfinite(per_seed), lr, rho, eps)
        return per_seed

    return fused_step


# -- the flat step: one buffer per state, one RMSprop loop ----------------------------------
def _flat_grads(forward, backward, layout, buf, obs, action, reward, terminal, next_obs, active,
                masks, gamma):  # fmt: skip
    """``_grads`` of the models in ``buf`` (2, S, P): [0] the online, [1] the target
    parameters, each model's parameters one row of P floats (``layout``: name, offset,
    shape)."""
    s = buf.shape[1]

    def views(block):
        return [block[:, o : o + math.prod(sh)].reshape(s, *sh) for _, o, sh in layout]

    names = tuple(n for n, _, _ in layout)
    return _grads(forward, backward, names, views(buf[0]), views(buf[1]), obs, action, reward,
                  terminal, next_obs, active, masks, gamma)  # fmt: skip


def _flat_step_of(forward, backward):
    """The flat step of one architecture (``_flat_step``), as one function to compile."""

    def flat_step(layout, buf, sq, obs, action, reward, terminal, next_obs, active, masks, gamma,
                  lr, rho, eps):  # fmt: skip
        return _flat_step(forward, backward, layout, buf, sq, obs, action, reward, terminal,
                          next_obs, active, masks, gamma, lr, rho, eps)  # fmt: skip

    return flat_step


def _flat_step(forward, backward, layout, buf, sq, obs, action, reward, terminal, next_obs,
               active, masks, gamma, lr, rho, eps):  # fmt: skip
    """The flat step: ``_flat_grads``, then RMSprop as one elementwise loop over the online
    half of ``buf`` and ``sq`` (S, P), the squared-gradient averages."""
    s = buf.shape[1]
    per_seed, grads = _flat_grads(forward, backward, layout, buf, obs, action, reward, terminal,
                                  next_obs, active, masks, gamma)  # fmt: skip
    # A parameter with no gradient (w_hh with H = 1) takes no step, as in torch: its columns
    # are masked out (the mask is a constant of the compiled graph).
    g = torch.cat(
        [
            grads[n].reshape(s, -1) if n in grads else buf.new_zeros(s, math.prod(sh))
            for n, _, sh in layout
        ],
        dim=1,
    )
    step = (active & torch.isfinite(per_seed))[:, None]
    if len(grads) < len(layout):
        cols = torch.cat(
            [
                torch.full((math.prod(sh),), n in grads, dtype=torch.bool, device=buf.device)
                for n, _, sh in layout
            ]
        )
        step = step & cols
    online = buf[0]
    v_new = sq * rho + ((1.0 - rho) * g) * g
    p_new = online + ((-lr) * g) / (torch.sqrt(v_new) + eps)
    sq.copy_(torch.where(step, v_new, sq))
    online.copy_(torch.where(step, p_new, online))
    return per_seed


class FlatBuffers:
    """The online and target networks' parameters as views of one (2, S, P) buffer and the
    optimizer's squared averages as views of one (S, P) buffer, so that in-place changes
    through the networks and the optimizer (target syncs, checkpoint loads, snapshot loads)
    are the buffers' and the flat step sees them. Rebuilt after the models change (select)."""

    def __init__(self, online: StackedQNetwork, target: StackedQNetwork, optimizer):
        s = online.num_models
        params = list(online.parameters())
        self.layout, offset = [], 0
        for name, p in zip(online.names, params, strict=True):
            self.layout.append((name, offset, tuple(p.shape[1:])))
            offset += math.prod(p.shape[1:])  # not p[0]: zero models once every seed left
        self.layout = tuple(self.layout)
        ref = params[0]
        self.buf = torch.empty(2, s, offset, dtype=ref.dtype, device=ref.device)
        self.sq = torch.empty(s, offset, dtype=ref.dtype, device=ref.device)
        views = []
        with torch.no_grad():
            for (name, o, shape), v in zip(self.layout, optimizer.square_avg, strict=True):
                n = math.prod(shape)
                for half, net in enumerate((online, target)):
                    p = getattr(net, name)
                    self.buf[half, :, o : o + n] = p.detach().reshape(s, n)
                    p.data = self.buf[half, :, o : o + n].view(s, *shape)
                self.sq[:, o : o + n] = v.reshape(s, n)
                views.append(self.sq[:, o : o + n].view(s, *shape))
        optimizer.square_avg = views


def _as_tensor(x, device, dtype=None) -> torch.Tensor:
    t = torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else x
    return t.to(device=device, dtype=dtype)


# -- the public object ----------------------------------------------------------------------
class DQNUpdate:
    """One gradient step of ``online`` (target ``target``, optimizer ``optimizer``) per call.

    ``backend`` is 'autograd' (the reference), 'fused', or 'auto' (fused where
    ``compile_available``, else autograd); ``compile`` (None: where
    ``compile_available``) and ``compile_options`` (inductor options, None: the defaults)
    apply to 'fused'. ``info`` names the numeric path (for manifests). Holds no copies: it
    works on the networks' and the optimizer's tensors in place, so ``copy_from``,
    ``load_model_state`` and ``load_state_slice`` on them take effect at the next call.
    """

    def __init__(
        self,
        online: StackedQNetwork,
        target: StackedQNetwork,
        optimizer: StackedRMSprop,
        gamma: float,
        backend: str = "autograd",
        compile_options: dict | None = None,
        compile: bool | None = None,
    ):
        self.device = next(online.parameters()).device
        backend = _resolve(backend, self.device)
        self.online, self.target, self.optimizer = online, target, optimizer
        self.gamma, self.backend = float(gamma), backend
        if compile is None:
            compile = compile_available(self.device)
        self.compiled = backend in ("fused", "flat") and compile
        kind = online.network
        if self.compiled:
            self._step = _compiled_step(kind, self.device.type, compile_options, backend)
        else:
            self._step = _step_function(backend, kind)
        self.flat = FlatBuffers(online, target, optimizer) if backend == "flat" else None
        self.info = _describe(backend, self.compiled, compile_options, self.device)

    def select(self, indices: list[int]) -> None:
        """Keep only the models at ``indices`` in the networks and the optimizer."""
        indices = list(indices)
        self.online.select(indices)
        self.target.select(indices)
        self.target.requires_grad_(False)
        self.optimizer.select(indices, self.online.parameters())
        if self.flat is not None:
            self.flat = FlatBuffers(self.online, self.target, self.optimizer)

    def _inputs(self, obs, action, reward, terminal, next_obs, active, dropout_masks):
        dev = self.device
        return (
            _as_tensor(obs, dev, torch.float32),
            _as_tensor(action, dev, torch.int64),
            _as_tensor(reward, dev, torch.float32),
            _as_tensor(terminal, dev, torch.float32),
            _as_tensor(next_obs, dev, torch.float32),
            _as_tensor(np.asarray(active, dtype=bool), dev),
            None if dropout_masks is None else _as_tensor(dropout_masks, dev, torch.float32),
        )

    def __call__(
        self, obs, action, reward, terminal, next_obs, active: np.ndarray, dropout_masks=None
    ) -> np.ndarray:
        """One step; returns every seed's loss (S,) (float32; also for inactive seeds)."""
        if self.backend == "autograd":
            return self._autograd(obs, action, reward, terminal, next_obs, active, dropout_masks)
        inputs = self._inputs(obs, action, reward, terminal, next_obs, active, dropout_masks)
        obs_t, action_t, reward_t, terminal_t, next_t, active_t, masks = inputs
        opt = self.optimizer
        hyper = (self.gamma, float(opt.lr), float(opt.rho), float(opt.eps))
        if self.flat is not None:
            flat = self.flat
            with torch.no_grad():
                per_seed = self._step(flat.layout, flat.buf, flat.sq, obs_t, action_t, reward_t,
                                      terminal_t, next_t, active_t, masks, *hyper)  # fmt: skip
            return per_seed.cpu().numpy()
        names = tuple(self.online.names)
        params = [p.detach() for p in self.online.parameters()]
        tparams = [p.detach() for p in self.target.parameters()]
        sq = self.optimizer.square_avg
        with torch.no_grad():
            per_seed = self._step(names, params, sq, tparams, obs_t, action_t, reward_t,
                                  terminal_t, next_t, active_t, masks, *hyper)  # fmt: skip
        return per_seed.cpu().numpy()

    def _autograd_loss(self, obs_t, action_t, reward_t, terminal_t, next_t, active_t, masks):
        """The reference loss: per-seed MSE (S,) of the online Q of the taken actions against
        the TD targets, with the gradient of the active seeds' sum in the parameters' .grad.
        Seeds share no parameters, so the sum's gradient is each seed's own gradient."""
        with torch.no_grad():
            next_q = self.target(next_t).max(dim=2).values
            y = td_targets(reward_t, terminal_t, next_q, self.gamma)
        q = self.online(obs_t, masks)
        q_taken = q.gather(2, action_t[..., None])[..., 0]
        per_seed = ((q_taken - y) ** 2).mean(dim=1)  # MSE per seed (S,)
        self.optimizer.zero_grad()
        (per_seed * active_t).sum().backward()
        return per_seed

    def _autograd(self, obs, action, reward, terminal, next_obs, active, masks) -> np.ndarray:
        # DQNAgent.learn's former body (the reference numerics).
        dev = self.device
        ready = np.asarray(active, dtype=bool)
        per_seed = self._autograd_loss(
            _as_tensor(obs, dev, torch.float32),
            _as_tensor(action, dev, torch.int64),
            _as_tensor(reward, dev, torch.float32),
            _as_tensor(terminal, dev, torch.float32),
            _as_tensor(next_obs, dev, torch.float32),
            torch.from_numpy(ready).to(dev),
            masks,
        )
        losses_now = per_seed.detach().cpu().numpy()
        bad = ready & ~np.isfinite(losses_now)
        if bad.any():  # never apply a non-finite update; the caller stops those seeds
            ready = ready & ~bad
        self.optimizer.step(None if ready.all() else torch.from_numpy(ready).to(dev))
        return losses_now

    def gradients(self, obs, action, reward, terminal, next_obs, active, dropout_masks=None):
        """(per-seed losses, {name: gradient}) of this backend, without stepping (for tests).

        A parameter that gets no gradient (w_hh with a window of 1) is absent.
        """
        inputs = self._inputs(obs, action, reward, terminal, next_obs, active, dropout_masks)
        obs_t, action_t, reward_t, terminal_t, next_t, active_t, masks = inputs
        if self.backend == "autograd":
            per_seed = self._autograd_loss(*inputs)
            grads = {
                n: p.grad.detach().clone()
                for n, p in self.online.named_parameters()
                if p.grad is not None
            }
            self.optimizer.zero_grad()
            return per_seed.detach(), grads
        arch = self.online.architecture
        with torch.no_grad():
            if self.flat is not None:
                flat = self.flat
                return _flat_grads(arch.flat_forward, arch.backward, flat.layout, flat.buf, obs_t,
                                   action_t, reward_t, terminal_t, next_t, active_t, masks,
                                   self.gamma)  # fmt: skip
            names = tuple(self.online.names)
            params = [p.detach() for p in self.online.parameters()]
            tparams = [p.detach() for p in self.target.parameters()]
            return _grads(arch.forward, arch.backward, names, params, tparams, obs_t, action_t,
                          reward_t, terminal_t, next_t, active_t, masks, self.gamma)  # fmt: skip
