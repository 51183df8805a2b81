"""An exponential moving average of a model's weights, validated and shipped instead of them.

Why: the last epochs of a 30-epoch schedule still move the weights step to step, and
their running average is often a better-converged network at no cost at run time.
Measured (``TrainConfig.ema_decay`` 0.999, the shipped recipe otherwise): far ahead
early (val-200 AP 0.568 at epoch 4, against 0.493 for the shipped run, validated with
3x3 peaks) but level at the end, and on all 500 val images AP 0.765 / AP50 0.946
against 0.766 / 0.951 for the shipped weights. So it is off by default
(docs/detector.md); ``--ema-decay`` turns it on.

After each optimiser step ``t`` (1, 2, ...), every floating tensor of the state dict
(parameters and BatchNorm running statistics) moves as

    ema <- d ema + (1 - d) w,   d = min(decay, (1 + t) / (10 + t))

(the ramp keeps the random initial weights from lingering in the average during the
first few hundred steps). Integer buffers (BatchNorm's batch counter) are copied.
"""

from __future__ import annotations

import copy
from typing import Generic, TypeVar

import torch

M = TypeVar("M", bound=torch.nn.Module)


def ema_decay(decay: float, step: int) -> float:
    """The weight of the old average after optimiser step ``step`` (1-based)."""
    return min(decay, (1.0 + step) / (10.0 + step))


class WeightAverage(Generic[M]):
    """The running average of ``model``'s state; :attr:`module` is a model holding it."""

    def __init__(self, model: M, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"the average's decay must be in (0, 1), not {decay}")
        self.decay = decay
        self.module: M = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        d = ema_decay(self.decay, step)
        current = model.state_dict()
        for name, avg in self.module.state_dict().items():
            w = current[name].detach()
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(w.to(avg.dtype), alpha=1.0 - d)
            else:
                avg.copy_(w)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.module.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.module.load_state_dict(state)
