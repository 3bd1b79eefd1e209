"""The two Q-networks, as a stack of S independent models (one per seed).

Seeds train in lockstep: every parameter has a leading seed dimension and every layer is a
batched matrix product (``torch.baddbmm``), so S models cost one forward/backward instead of
S. Models never mix: seed k's output depends only on slice k of every parameter, and
S = 1 is the ordinary single network. Inputs are (S, B, H, 26) windows of H observations,
outputs (S, B, 5) Q-values.

Initialisation follows the Keras models of the original: Dense kernels ``lecun_uniform``
with zero biases (ROBOTIS); the GRU's input kernel is glorot-uniform and its biases zero
(Keras defaults), and each gate's 64x64 recurrent block is an orthogonal matrix (Keras makes
the whole 64x192 recurrent kernel orthogonal, i.e. blocks ~1/sqrt(3) smaller). Each seed
draws from its own torch.Generator.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn


def lecun_uniform(shape, fan_in: int, generator: torch.Generator) -> torch.Tensor:
    limit = math.sqrt(3.0 / fan_in)
    return (torch.rand(shape, generator=generator) * 2.0 - 1.0) * limit


def glorot_uniform(shape, fan_in: int, fan_out: int, generator: torch.Generator) -> torch.Tensor:
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    return (torch.rand(shape, generator=generator) * 2.0 - 1.0) * limit


def orthogonal(rows: int, cols: int, generator: torch.Generator) -> torch.Tensor:
    a = torch.randn(max(rows, cols), min(rows, cols), generator=generator, dtype=torch.float64)
    q, r = torch.linalg.qr(a)
    q = q * torch.sign(torch.diagonal(r))  # make the decomposition unique
    q = q if rows >= cols else q.T
    return q[:rows, :cols].to(torch.float32)


# -- the architectures: each computation written once ----------------------------------------
# A layer is ``affine(x, w, b)``: the module's is ``torch.baddbmm`` (the reference numerics of
# every committed run), the fused step's ``bmm`` then ``+ b`` (repro.agents.update: compiled,
# the bias add fuses into the next elementwise op). The two round differently, so both stay.
def baddbmm_affine(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.baddbmm(b, x, w)


def bmm_affine(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    # Not baddbmm: it first copies the broadcast bias into its output (a slow strided copy).
    return torch.bmm(x, w) + b


def _bt(x: torch.Tensor) -> torch.Tensor:
    return x.transpose(1, 2)


def _relu_back(grad: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
    return torch.where(out > 0, grad, 0.0)  # autograd's threshold_backward


def _mlp_init(obs_dim: int, history: int, h: int, n_out: int, g: torch.Generator) -> dict:
    n_in = obs_dim * history  # the window's H observations concatenated
    return {
        "w1": lecun_uniform((n_in, h), n_in, g),
        "b1": torch.zeros(1, h),
        "w2": lecun_uniform((h, h), h, g),
        "b2": torch.zeros(1, h),
        "w3": lecun_uniform((h, n_out), h, g),
        "b3": torch.zeros(1, n_out),
    }


def _mlp_forward(p: dict, windows: torch.Tensor, masks: torch.Tensor | None, affine):
    """Q-values of the MLP, and what its backward needs (the window's observations
    concatenated, oldest first; history 1: the observation itself)."""
    s, b, hist, d = windows.shape
    x0 = windows.reshape(s, b, hist * d)
    h1 = torch.relu(affine(x0, p["w1"], p["b1"]))
    h2 = torch.relu(affine(h1, p["w2"], p["b2"]))
    h2d = h2 * masks if masks is not None else h2
    return affine(h2d, p["w3"], p["b3"]), (x0, h1, h2, h2d)


def _mlp_backward(p: dict, saved, dq: torch.Tensor, masks: torch.Tensor | None) -> dict:
    """Closed-form gradients of the MLP (``dq``: of the loss w.r.t. its Q-values)."""
    x0, h1, h2, h2d = saved
    g = {"w3": torch.bmm(_bt(h2d), dq), "b3": dq.sum(1, keepdim=True)}
    d = torch.bmm(dq, _bt(p["w3"]))
    if masks is not None:
        d = d * masks
    d = _relu_back(d, h2)
    g["w2"], g["b2"] = torch.bmm(_bt(h1), d), d.sum(1, keepdim=True)
    d = _relu_back(torch.bmm(d, _bt(p["w2"])), h1)
    g["w1"], g["b1"] = torch.bmm(_bt(x0), d), d.sum(1, keepdim=True)
    return g


def _gru_init(obs_dim: int, history: int, h: int, n_out: int, g: torch.Generator) -> dict:
    # Gate order (reset, update, new) as torch.nn.GRU; reset applied after the recurrent
    # product (Keras reset_after=True, the TF2 default).
    w_hh = torch.cat([orthogonal(h, h, g) for _ in range(3)], dim=1)
    return {
        "w_in": lecun_uniform((obs_dim, h), obs_dim, g),
        "b_in": torch.zeros(1, h),
        "w_ih": glorot_uniform((h, 3 * h), h, 3 * h, g),
        "b_ih": torch.zeros(1, 3 * h),
        "w_hh": w_hh,
        "b_hh": torch.zeros(1, 3 * h),
        "w1": lecun_uniform((h, h), h, g),
        "b1": torch.zeros(1, h),
        "w2": lecun_uniform((h, n_out), h, g),
        "b2": torch.zeros(1, n_out),
    }


def gru_cell(gx: torch.Tensor, gh: torch.Tensor, state: torch.Tensor):
    """One GRU step from the input and recurrent gate pre-activations: the new state and
    the gates (r, z, n, hn) its backward needs."""
    h = state.shape[-1]
    # r and z in one elementwise pass (each element as sigmoid(x + h): the same bits as two)
    r, z = torch.sigmoid(gx[..., : 2 * h] + gh[..., : 2 * h]).split(h, dim=-1)
    hn = gh[..., 2 * h :]
    n = torch.tanh(gx[..., 2 * h :] + r * hn)
    return n + z * (state - n), (r, z, n, hn)  # (1 - z) * n + z * state


def _gru_forward(p: dict, windows: torch.Tensor, masks: None, affine, time_major=False):
    """Q-values of the GRU network over the H-step window (no dropout: ``masks`` is None),
    and what its backward needs.

    The time-distributed layers see the B windows' H observations as B * H rows: window-major
    (the reference order) or, with ``time_major``, step-major, so that each step's B rows are
    one block (the flat step: its gate loops and the backward's gradients read and write
    whole blocks). The same products on permuted rows; the weight gradients sum in another
    order."""
    s, b, hist, d = windows.shape
    h = p["w_hh"].shape[1]
    # Time-distributed dense layer and the GRU's input projection for all steps at once.
    if time_major:
        xin = windows.transpose(1, 2).reshape(s, hist * b, d)
    else:
        xin = windows.reshape(s, b * hist, d)
    x = torch.relu(affine(xin, p["w_in"], p["b_in"]))
    gates_x = affine(x, p["w_ih"], p["b_ih"])
    if time_major:
        per_step = gates_x.reshape(s, hist, b, 3 * h).unbind(dim=1)
    else:  # unbind (not indexing) keeps backward from zero-filling whole buffers per step
        per_step = gates_x.reshape(s, b, hist, 3 * h).unbind(dim=2)
    state = None  # the zero initial state: its recurrent product is just the bias
    steps = []
    for gx in per_step:
        if state is None:
            gh = p["b_hh"].expand(s, b, 3 * h)
            state = windows.new_zeros(s, b, h)
        else:
            gh = affine(state, p["w_hh"], p["b_hh"])
        new_state, gates = gru_cell(gx, gh, state)
        steps.append((state, *gates))
        state = new_state
    y1 = torch.relu(affine(state, p["w1"], p["b1"]))
    return affine(y1, p["w2"], p["b2"]), (xin, x, steps, state, y1, time_major)


def _gru_backward(p: dict, saved, dq: torch.Tensor, masks: None) -> dict:
    """Closed-form gradients of the GRU network (backpropagation through the H steps), in
    the forward's row order."""
    xin, x, steps, last, y1, time_major = saved
    s, b, _ = dq.shape
    hist = len(steps)
    g = {"w2": torch.bmm(_bt(y1), dq), "b2": dq.sum(1, keepdim=True)}
    d = _relu_back(torch.bmm(dq, _bt(p["w2"])), y1)
    g["w1"], g["b1"] = torch.bmm(_bt(last), d), d.sum(1, keepdim=True)
    dh = torch.bmm(d, _bt(p["w1"]))
    d_gx: list = [None] * hist
    d_gh, prevs = [], []
    for t in range(hist - 1, -1, -1):
        prev, r, z, n, hn = steps[t]
        # state' = n + z (prev - n)
        dan = dh * (1.0 - z) * (1.0 - n * n)  # through n = tanh(xn + r hn)
        dar = dan * hn * r * (1.0 - r)  # through r = sigmoid(xr + hr)
        daz = dh * (prev - n) * z * (1.0 - z)  # through z = sigmoid(xz + hz)
        d_gx[t] = torch.cat([dar, daz, dan], dim=-1)
        gh_t = torch.cat([dar, daz, dan * r], dim=-1)
        # gh = prev @ w_hh + b_hh (at t = 0 the zero state leaves only the bias)
        if time_major:  # each step's recurrent gradients at once: no concatenated copy
            g["b_hh"] = _accumulate(g.get("b_hh"), gh_t.sum(1, keepdim=True))
            if t > 0:
                g["w_hh"] = _accumulate(g.get("w_hh"), torch.bmm(_bt(prev), gh_t))
        else:
            d_gh.append(gh_t)
            if t > 0:
                prevs.append(prev)
        if t > 0:
            dh = dh * z + torch.bmm(gh_t, _bt(p["w_hh"]))
    if not time_major:
        d_gh_all = torch.cat(d_gh, dim=1)  # steps H-1 .. 0, B rows each
        g["b_hh"] = d_gh_all.sum(1, keepdim=True)
        if prevs:  # one product for the H-1 recurrent steps (the first B * (H-1) rows)
            g["w_hh"] = torch.bmm(_bt(torch.cat(prevs, dim=1)), d_gh_all[:, : b * len(prevs)])
        dgx = torch.stack(d_gx, dim=2).reshape(s, b * hist, -1)
    else:
        dgx = torch.cat(d_gx, dim=1)  # step-major rows, as x
    g["w_ih"], g["b_ih"] = torch.bmm(_bt(x), dgx), dgx.sum(1, keepdim=True)
    dx = _relu_back(torch.bmm(dgx, _bt(p["w_ih"])), x)
    g["w_in"], g["b_in"] = torch.bmm(_bt(xin), dx), dx.sum(1, keepdim=True)
    return g


def _accumulate(total: torch.Tensor | None, term: torch.Tensor) -> torch.Tensor:
    return term if total is None else total + term


@dataclass(frozen=True)
class Architecture:
    """One network kind: its parameters, forward and closed-form backward."""

    init: Callable  # (obs_dim, history, hidden, num_actions, generator) -> {name: tensor}
    forward: Callable  # (params, windows, dropout masks, affine) -> (Q-values, saved)
    backward: Callable  # (params, saved, dQ, dropout masks) -> {name: gradient}
    dropout: bool  # whether it takes dropout masks (the MLP's, before its last layer)
    fixed_window: bool  # whether it takes exactly ``history`` observations (concatenated)
    # The forward of the opt-in flat update (repro.agents.update), as measured fastest per kind
    # (docs/speed.md): the GRU's with step-major rows.
    flat_forward: Callable


ARCHITECTURES = {
    "mlp": Architecture(
        _mlp_init,
        _mlp_forward,
        _mlp_backward,
        dropout=True,
        fixed_window=True,
        flat_forward=_mlp_forward,
    ),
    "gru": Architecture(
        _gru_init,
        _gru_forward,
        _gru_backward,
        dropout=False,
        fixed_window=False,
        flat_forward=functools.partial(_gru_forward, time_major=True),
    ),
}
"""Every network kind ``AgentConfig.network`` may name (``schema.NETWORKS``), by name."""


def architecture(network: str) -> Architecture:
    """The registered architecture of ``network``; ValueError (one line) for another name."""
    try:
        return ARCHITECTURES[network]
    except (KeyError, TypeError):
        raise ValueError(
            f"network must be one of {sorted(ARCHITECTURES)} (repro.agents.networks."
            f"ARCHITECTURES), got {network!r}"
        ) from None


class StackedQNetwork(nn.Module):
    """S Q-networks of one architecture, parameters stacked on dim 0.

    Parameters are registered in a fixed order (``names``) so that slicing, stacking and
    checkpoints are simple loops.
    """

    def __init__(
        self,
        network: str,
        obs_dim: int,
        num_actions: int,
        hidden: int,
        dropout: float,
        generators: list[torch.Generator],
        history: int = 1,
    ):
        super().__init__()
        self.architecture = architecture(network)
        self.network, self.obs_dim, self.num_actions = network, obs_dim, num_actions
        self.history = history
        self.hidden, self.dropout = hidden, dropout
        per_seed = [
            self.architecture.init(obs_dim, history, hidden, num_actions, g) for g in generators
        ]
        for name in per_seed[0]:
            self.register_parameter(name, nn.Parameter(torch.stack([p[name] for p in per_seed])))

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.named_parameters()]

    @property
    def num_models(self) -> int:
        return next(self.parameters()).shape[0]

    def forward(self, windows: torch.Tensor, dropout_masks: torch.Tensor | None = None):
        """Q-values (S, B, A) of windows (S, B, H, obs_dim).

        ``dropout_masks`` (S, B, hidden), already scaled by 1/(1-p), switches the MLP's
        dropout on; masks come from the caller so that each seed draws from its own RNG.
        """
        hist = windows.shape[2]
        if self.architecture.fixed_window and hist != self.history:
            raise ValueError(f"the {self.network} takes windows of {self.history}, got {hist}")
        params = self._parameters  # {name: parameter}, as named_parameters() without its walk
        masks = dropout_masks if self.architecture.dropout else None
        return self.architecture.forward(params, windows, masks, baddbmm_affine)[0]

    @torch.no_grad()
    def copy_from(self, other: StackedQNetwork, models: list[int] | None = None) -> None:
        """Copy parameters of ``other`` (all models, or only those indexed) into self."""
        for mine, theirs in zip(self.parameters(), other.parameters(), strict=True):
            if models is None:
                mine.copy_(theirs)
            else:
                mine[models] = theirs[models]

    def model_state(self, k: int) -> dict[str, torch.Tensor]:
        """Model k's parameters as an unstacked state dict (for a checkpoint)."""
        return {name: p.detach()[k].clone() for name, p in self.named_parameters()}

    @torch.no_grad()
    def load_model_state(self, k: int, state: dict[str, torch.Tensor]) -> None:
        expected = set(self.names)
        if set(state) != expected:
            raise ValueError(
                f"checkpoint parameters {sorted(state)} do not match "
                f"the {self.network} network {sorted(expected)}"
            )
        for name, p in self.named_parameters():
            if state[name].shape != p.shape[1:]:
                raise ValueError(
                    f"parameter {name}: shape {tuple(state[name].shape)} "
                    f"!= expected {tuple(p.shape[1:])}"
                )
            p[k] = state[name]

    @torch.no_grad()
    def select(self, models: list[int]) -> None:
        """Keep only the models at ``models``, in that order (seeds that finished leave)."""
        for name, p in list(self.named_parameters()):
            setattr(self, name, nn.Parameter(p.detach()[models].clone(), p.requires_grad))

    @torch.no_grad()
    def copy_models(self, models: list[int]) -> StackedQNetwork:
        """A new network of the models at ``models`` (``self`` is unchanged);
        ``copy_models([k])`` is seed k's network on its own, e.g. for its evaluation."""
        new = copy.deepcopy(self)
        new.select(models)
        return new
