"""``kl``: first-order KL-ball dual, in value units."""

from __future__ import annotations

from disa_iql.penalties.base import DivergenceDualPenalty
from disa_iql.penalties.registry import register_penalty


@register_penalty("kl")
class KLPenalty(DivergenceDualPenalty):
    """P / alpha_t = sqrt(2 rho_KL(N)) std_batch V(s'), rho_KL = min(rho_max, c / N)."""

    radius_factor = 2.0
