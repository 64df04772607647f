"""Exponential moving average (EMA) of the trainable weights of a training run.

After every optimiser step the average moves towards the weights by (1 − decay).  The average
starts at zero and is divided by (1 − decay^n) when read (n = updates so far), as Adam corrects its
moments, so it weighs only the weights the run has visited and never the initialisation more than
they do: after n steps the weight of step n − k is (1 − decay)·decay^k / (1 − decay^n), about
1 / (1 − decay) steps of horizon.  Off by default (`TrainConfig.ema_decay = 0`); see
docs/training.md.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

import torch

logger = logging.getLogger(__name__)


class WeightAverage:
    """EMA of `params` (the optimiser's parameters, in a fixed order) with per-step `decay`."""

    def __init__(self, params: list[torch.nn.Parameter], decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay={decay} must lie in (0, 1)")
        self.decay = decay
        self.params = params
        self.sums = [torch.zeros_like(p, dtype=torch.float32) for p in params]
        self.updates = 0

    @torch.no_grad()
    def update(self) -> None:
        """Fold the parameters' current values in (call after each optimiser step)."""
        for s, p in zip(self.sums, self.params):
            s.mul_(self.decay).add_(p.detach().float(), alpha=1.0 - self.decay)
        self.updates += 1

    @torch.no_grad()
    def averages(self) -> list[torch.Tensor]:
        """The bias-corrected averages, one per parameter (the parameters themselves before any update)."""
        if self.updates == 0:
            return [p.detach().clone() for p in self.params]
        scale = 1.0 / (1.0 - self.decay ** self.updates)
        return [(s * scale).to(p.dtype) for s, p in zip(self.sums, self.params)]

    @contextmanager
    def swapped_in(self) -> Iterator[None]:
        """Within the block the parameters hold the averages; their own values come back after it."""
        own = [p.detach().clone() for p in self.params]
        with torch.no_grad():
            for p, a in zip(self.params, self.averages()):
                p.copy_(a)
        try:
            yield
        finally:
            with torch.no_grad():
                for p, o in zip(self.params, own):
                    p.copy_(o)

    def state_tensors(self, prefix: str) -> dict[str, torch.Tensor]:
        """The running sums and the update count, for a resumable train state."""
        out = {f"{prefix}{i}": s.contiguous().clone() for i, s in enumerate(self.sums)}
        out[f"{prefix}updates"] = torch.tensor(self.updates, dtype=torch.int64)
        return out

    def load_state_tensors(self, tensors: dict[str, torch.Tensor], prefix: str) -> None:
        """Restore what `state_tensors` wrote; a missing or mis-shaped entry raises KeyError/ValueError."""
        for i, s in enumerate(self.sums):
            t = tensors[f"{prefix}{i}"]
            if tuple(t.shape) != tuple(s.shape):
                raise ValueError(f"{prefix}{i}: shape {tuple(t.shape)} in the state, parameter {tuple(s.shape)}")
            s.copy_(t)
        self.updates = int(tensors[f"{prefix}updates"])
