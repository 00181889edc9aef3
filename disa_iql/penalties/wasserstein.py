"""``wasserstein``: first-order Wasserstein (Lipschitz) penalty, in value units."""

from __future__ import annotations

import math

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs, inverse_power_radius
from disa_iql.penalties.registry import register_penalty


@register_penalty("wasserstein")
class WassersteinPenalty(Penalty):
    """P / alpha_t = eps(N) ||grad_{s'} V(s')||_2, eps = c / sqrt(N).

    Args:
        alpha_0: initial weight (dimensionless; P is in value units).
        c: transport radius scale, in (normalised) observation units.
    """

    requires_value_grad = True

    def __init__(self, alpha_0: float = 1.0, c: float = 0.05) -> None:
        super().__init__(alpha_0)
        self.c = c

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        if inputs.next_value_grad is None:
            raise ValueError("wasserstein needs next_value_grad (requires_value_grad=True)")
        eps = inverse_power_radius(self.clamped_count(inputs), self.c, 0.5, math.inf)
        return eps * inputs.next_value_grad.norm(dim=-1)
