"""``chi2``: chi-square-ball dual (valid while the dual weights stay non-negative)."""

from __future__ import annotations

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs, batch_std, inverse_power_radius
from disa_iql.penalties.registry import register_penalty


@register_penalty("chi2")
class Chi2Penalty(Penalty):
    """P / alpha_t = sqrt(rho_chi(N)) std_batch V(s'), rho_chi = min(rho_max, c / N).

    Args:
        alpha_0: initial weight (dimensionless; P is in value units).
        c: chi-square radius scale.
        rho_max: largest chi-square radius.
    """

    def __init__(self, alpha_0: float = 1.0, c: float = 0.1, rho_max: float = 1.0) -> None:
        super().__init__(alpha_0)
        self.c = c
        self.rho_max = rho_max

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        rho = inverse_power_radius(self.clamped_count(inputs), self.c, 1.0, self.rho_max)
        return rho.sqrt() * batch_std(inputs.next_value)
