"""``kl``: first-order KL-ball dual, in value units."""

from __future__ import annotations

from dataclasses import dataclass

from disa_iql.penalties.base import DivergenceDualConfig, DivergenceDualPenalty
from disa_iql.penalties.registry import register_penalty


@dataclass
class KLPenaltyConfig(DivergenceDualConfig):
    name: str = "kl"


@register_penalty
class KLPenalty(DivergenceDualPenalty):
    """P / alpha_t = sqrt(2 rho_KL(N)) std_batch V(s'), rho_KL = min(rho_max, c / N)."""

    Config = KLPenaltyConfig
    radius_factor = 2.0
