"""``kl``: first-order KL-ball dual, in value units."""

from __future__ import annotations

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs, batch_std, inverse_power_radius
from disa_iql.penalties.registry import register_penalty


@register_penalty("kl")
class KLPenalty(Penalty):
    """P / alpha_t = sqrt(2 rho_KL(N)) std_batch V(s'), rho_KL = min(rho_max, c / N).

    Args:
        alpha_0: initial weight (dimensionless; P is in value units).
        c: KL radius scale.
        rho_max: largest KL radius.
    """

    def __init__(self, alpha_0: float = 1.0, c: float = 0.1, rho_max: float = 1.0) -> None:
        super().__init__(alpha_0)
        self.c = c
        self.rho_max = rho_max

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        rho = inverse_power_radius(self.clamped_count(inputs), self.c, 1.0, self.rho_max)
        return (2 * rho).sqrt() * batch_std(inputs.next_value)
