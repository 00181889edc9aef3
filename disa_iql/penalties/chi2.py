"""``chi2``: chi-square-ball dual (valid while the dual weights stay non-negative)."""

from __future__ import annotations

from dataclasses import dataclass

from disa_iql.penalties.base import DivergenceDualConfig, DivergenceDualPenalty
from disa_iql.penalties.registry import register_penalty


@dataclass
class Chi2PenaltyConfig(DivergenceDualConfig):
    name: str = "chi2"


@register_penalty
class Chi2Penalty(DivergenceDualPenalty):
    """P / alpha_t = sqrt(rho_chi(N)) std_batch V(s'), rho_chi = min(rho_max, c / N)."""

    Config = Chi2PenaltyConfig
    radius_factor = 1.0
