"""``wasserstein``: first-order Wasserstein (Lipschitz) penalty, in value units."""

from __future__ import annotations

import math
from dataclasses import dataclass

from torch import Tensor

from disa_iql.penalties.base import (
    Penalty,
    PenaltyInputs,
    RadiusPenaltyConfig,
    inverse_power_radius,
)
from disa_iql.penalties.registry import register_penalty


@dataclass
class WassersteinPenaltyConfig(RadiusPenaltyConfig):
    """``c``: transport radius scale, in observation units."""

    name: str = "wasserstein"
    c: float = 0.05


@register_penalty
class WassersteinPenalty(Penalty):
    """P / alpha_t = eps(N) ||grad_{s'} V(s')||_2, eps = c / sqrt(N)."""

    Config = WassersteinPenaltyConfig
    requires_value_grad = True

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        if inputs.next_value_grad is None:
            raise ValueError("wasserstein needs next_value_grad (requires_value_grad=True)")
        eps = inverse_power_radius(self.clamped_count(inputs), self.config.c, 0.5, math.inf)
        return eps * inputs.next_value_grad.norm(dim=-1)
