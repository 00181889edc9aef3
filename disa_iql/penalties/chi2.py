"""``chi2``: chi-square-ball dual (valid while the dual weights stay non-negative)."""

from __future__ import annotations

from disa_iql.penalties.base import DivergenceDualPenalty
from disa_iql.penalties.registry import register_penalty


@register_penalty("chi2")
class Chi2Penalty(DivergenceDualPenalty):
    """P / alpha_t = sqrt(rho_chi(N)) std_batch V(s'), rho_chi = min(rho_max, c / N)."""

    radius_factor = 1.0
