"""RMSprop over stacked models, with a per-model mask.

The update is elementwise, so one optimizer over stacked parameters is exactly S
independent optimizers. The mask lets a model sit out a step (its parameters and its
squared-gradient average untouched), which keeps a seed's trajectory independent of the
seeds it is batched with (e.g. one seed still filling its replay while others train).
Same formula as ``torch.optim.RMSprop`` (alpha = rho, no momentum, not centred) and as the
Keras RMSprop of the original: p -= lr * g / (sqrt(v) + eps), v = rho v + (1 - rho) g^2.
"""

from __future__ import annotations

import torch


class StackedRMSprop:
    def __init__(self, params, lr: float, rho: float, eps: float):
        self.params = list(params)
        self.lr, self.rho, self.eps = lr, rho, eps
        self.square_avg = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, active: torch.Tensor | None = None) -> None:
        """One update; ``active`` (S,) bool selects the models that take it (None = all)."""
        for p, v in zip(self.params, self.square_avg, strict=True):
            g = p.grad
            if g is None:  # unused parameter (w_hh with a window of 1): no step, as torch
                continue
            if active is None:
                v.mul_(self.rho).addcmul_(g, g, value=1.0 - self.rho)
                p.addcdiv_(g, v.sqrt().add_(self.eps), value=-self.lr)
            else:
                ga, va = g[active], v[active]
                va.mul_(self.rho).addcmul_(ga, ga, value=1.0 - self.rho)
                v[active] = va
                p[active] = p[active].addcdiv(ga, va.sqrt().add_(self.eps), value=-self.lr)

    @torch.no_grad()
    def select(self, models: list[int], params) -> None:
        """Keep only the models at ``models``: ``params`` are the network's parameters after
        its own ``select``; the squared-gradient averages are sliced to match."""
        self.params = list(params)
        self.square_avg = [v[models].clone() for v in self.square_avg]
        if [v.shape for v in self.square_avg] != [p.shape for p in self.params]:
            raise ValueError("optimizer state does not match the selected parameters")

    def state_slice(self, k: int) -> list[torch.Tensor]:
        return [v[k].clone() for v in self.square_avg]

    @torch.no_grad()
    def load_state_slice(self, k: int, tensors: list[torch.Tensor]) -> None:
        if len(tensors) != len(self.square_avg):
            raise ValueError("optimizer state does not match the network")
        for v, t in zip(self.square_avg, tensors, strict=True):
            v[k] = t
