"""``tv``: first-order total-variation robust backup, in value units."""

from __future__ import annotations

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs, inverse_power_radius
from disa_iql.penalties.registry import register_penalty


@register_penalty("tv")
class TVPenalty(Penalty):
    """P / alpha_t = rho_TV(N) (V(s') - min_batch V(s')), rho_TV = min(1, c / sqrt(N)).

    Args:
        alpha_0: initial weight (dimensionless; P is in value units).
        c: radius scale of the TV ball.
    """

    def __init__(self, alpha_0: float = 1.0, c: float = 0.5) -> None:
        super().__init__(alpha_0)
        self.c = c

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        rho = inverse_power_radius(self.clamped_count(inputs), self.c, 0.5, 1.0)
        return rho * (inputs.next_value - inputs.next_value.min())
