"""A running average of a model's weights: the weights that evaluation uses.

Training acts, peeks and learns with the model's own weights, and after every optimizer step
this average moves toward them, w̄ ← d_t·w̄ + (1 − d_t)·w with d_t = min(decay, (1 + t)/(10 + t))
at step t (so that a short run is not an average of its initial weights). Every floating-point
entry of the state dict is averaged; the others (batchnorm's step counter) are copied. At a
constant learning rate the last update's weights carry that update's noise, and both what the
readout answers and which move the Q head ranks first change from one checkpoint to the next
(docs/learning.md, "Averaged weights"); the average smooths that out.

What it does not do: it never acts or learns (training's trajectory is the same, bit for bit,
with or without it), and it is not a target network: no target is computed from it.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn


class WeightAverage:
    """The exponential moving average of ``model``'s state dict (module doc)."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"the weight average's decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.steps = 0
        self.weights: dict[str, torch.Tensor] = {k: v.detach().clone() for k, v in model.state_dict().items()}

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average toward ``model``'s current weights (after an optimizer step)."""
        d = min(self.decay, (1 + self.steps) / (10 + self.steps))
        for key, value in model.state_dict().items():
            kept = self.weights[key]
            if kept.is_floating_point():
                kept.mul_(d).add_(value.detach(), alpha=1.0 - d)
            else:
                kept.copy_(value)
        self.steps += 1

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps (:func:`checkpoint.save`'s ``average``)."""
        return {"decay": self.decay, "steps": self.steps, "model": self.weights}

    def load(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's :meth:`state` (same model)."""
        if set(state["model"]) != set(self.weights):
            raise ValueError("the checkpoint's weight average does not fit the model")
        self.steps = int(state["steps"])
        for key, value in state["model"].items():
            self.weights[key].copy_(value)
