"""Exponential moving average of a model's weights, with the warm-up of Diffusion Policy."""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn

from diffusion_framework.common.checks import INDEX, POSITIVE, check, fail


@dataclass
class EMAConfig:
    """train.yaml's `ema.*`, the average's warm-up (see `EMA`); checked when built."""

    update_after_step: int = 0
    inv_gamma: float = 1.0
    power: float = 0.75
    min_value: float = 0.0
    max_value: float = 0.9999

    def __post_init__(self) -> None:
        check(self, INDEX, "update_after_step")
        check(self, POSITIVE, "inv_gamma", "power")
        if not 0 <= self.min_value <= 1:
            fail("min_value", self.min_value, "a number in [0, 1]")
        if not self.min_value <= self.max_value <= 1:
            fail("max_value", self.max_value, "a number in [min_value, 1]")


class EMA:
    """Keeps `self.model`, an averaged copy of the trained model.

    decay(step) = 1 - (1 + step / inv_gamma) ** -power, clipped to [min_value, max_value] and 0
    during the first `update_after_step` steps, so early noisy weights are forgotten quickly.
    Buffers (e.g. the normalizer) are copied, not averaged. `settings` are `EMAConfig`'s fields.
    """

    def __init__(self, model: nn.Module, **settings):
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.settings = EMAConfig(**settings)
        self.optimization_step = 0

    def decay(self, step: int) -> float:
        s = self.settings
        step = max(0, step - s.update_after_step - 1)
        if step <= 0:
            return 0.0
        value = 1.0 - (1.0 + step / s.inv_gamma) ** -s.power
        return max(s.min_value, min(value, s.max_value))

    @torch.no_grad()
    def step(self, model: nn.Module) -> None:
        """Blend the trained model's current weights into the average."""
        d = self.decay(self.optimization_step)
        averaged, trained = list(self.model.parameters()), [p.detach() for p in model.parameters()]
        if averaged:  # one multi-tensor kernel per op instead of one per parameter
            torch._foreach_lerp_(averaged, [p.to(a.dtype) for a, p in zip(averaged, trained)], 1.0 - d)
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        self.optimization_step += 1

    @torch.no_grad()
    def copy_from(self, model: nn.Module) -> None:
        """Reset the average to `model`'s weights (e.g. after loading or refitting)."""
        self.model.load_state_dict(model.state_dict())
