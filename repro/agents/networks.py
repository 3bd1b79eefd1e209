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
import math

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
        if network not in ("mlp", "gru"):
            raise ValueError(f"network must be 'mlp' or 'gru', got {network!r}")
        self.network, self.obs_dim, self.num_actions = network, obs_dim, num_actions
        self.history = history  # the MLP takes the window's H observations concatenated
        self.hidden, self.dropout = hidden, dropout
        per_seed = [self._init_one(g) for g in generators]
        for name in per_seed[0]:
            self.register_parameter(name, nn.Parameter(torch.stack([p[name] for p in per_seed])))

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.named_parameters()]

    @property
    def num_models(self) -> int:
        return next(self.parameters()).shape[0]

    def _init_one(self, g: torch.Generator) -> dict[str, torch.Tensor]:
        n_in, h, n_out = self.obs_dim, self.hidden, self.num_actions
        if self.network == "mlp":
            n_in = n_in * self.history
            return {
                "w1": lecun_uniform((n_in, h), n_in, g),
                "b1": torch.zeros(1, h),
                "w2": lecun_uniform((h, h), h, g),
                "b2": torch.zeros(1, h),
                "w3": lecun_uniform((h, n_out), h, g),
                "b3": torch.zeros(1, n_out),
            }
        # Gate order (reset, update, new) as torch.nn.GRU; reset applied after the recurrent
        # product (Keras reset_after=True, the TF2 default).
        w_hh = torch.cat([orthogonal(h, h, g) for _ in range(3)], dim=1)
        return {
            "w_in": lecun_uniform((n_in, h), n_in, g),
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

    def forward(self, windows: torch.Tensor, dropout_masks: torch.Tensor | None = None):
        """Q-values (S, B, A) of windows (S, B, H, obs_dim).

        ``dropout_masks`` (S, B, hidden), already scaled by 1/(1-p), switches the MLP's
        dropout on; masks come from the caller so that each seed draws from its own RNG.
        """
        s, b, hist, d = windows.shape
        if self.network == "mlp":
            if hist != self.history:
                raise ValueError(f"the mlp takes windows of {self.history}, got {hist}")
            x = windows.reshape(s, b, hist * d)  # oldest first, the newest observation last
            x = torch.relu(torch.baddbmm(self.b1, x, self.w1))
            x = torch.relu(torch.baddbmm(self.b2, x, self.w2))
            if dropout_masks is not None:
                x = x * dropout_masks
            return torch.baddbmm(self.b3, x, self.w3)
        h = self.hidden
        # Time-distributed dense layer and the GRU's input projection for all steps at once.
        x = torch.relu(torch.baddbmm(self.b_in, windows.reshape(s, b * hist, d), self.w_in))
        gates_x = torch.baddbmm(self.b_ih, x, self.w_ih).reshape(s, b, hist, 3 * h)
        state = None  # the zero initial state: its recurrent product is just the bias
        # unbind (not indexing) keeps backward from zero-filling whole buffers per step.
        for gx in gates_x.unbind(dim=2):
            if state is None:
                gh = self.b_hh.expand(s, b, 3 * h)
                state = windows.new_zeros(s, b, h)
            else:
                gh = torch.baddbmm(self.b_hh, state, self.w_hh)
            xr, xz, xn = gx.chunk(3, dim=-1)
            hr, hz, hn = gh.chunk(3, dim=-1)
            r = torch.sigmoid(xr + hr)
            z = torch.sigmoid(xz + hz)
            n = torch.tanh(xn + r * hn)
            state = n + z * (state - n)  # (1 - z) * n + z * state
        x = torch.relu(torch.baddbmm(self.b1, state, self.w1))
        return torch.baddbmm(self.b2, x, self.w2)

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
