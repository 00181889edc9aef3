"""Loss modules: :class:`FusedIQLLoss` (IQL, one pass) and :class:`DiSAIQLLoss`."""

from disa_iql.losses.disa_iql import DiSAIQLLoss
from disa_iql.losses.iql import FusedIQLLoss

__all__ = ["DiSAIQLLoss", "FusedIQLLoss"]
