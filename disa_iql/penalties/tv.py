"""``tv``: first-order total-variation robust backup, in value units."""

from __future__ import annotations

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
class TVPenaltyConfig(RadiusPenaltyConfig):
    """``c``: radius scale of the TV ball."""

    name: str = "tv"
    c: float = 0.5


@register_penalty
class TVPenalty(Penalty):
    """P / alpha_t = rho_TV(N) (V(s') - min_batch V(s')), rho_TV = min(1, c / sqrt(N))."""

    Config = TVPenaltyConfig

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        rho = inverse_power_radius(self.clamped_count(inputs), self.config.c, 0.5, 1.0)
        return rho * (inputs.next_value - inputs.next_value.min())
