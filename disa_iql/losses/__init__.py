"""Loss modules: :class:`FusedIQLLoss` (IQL, one pass), :class:`DiSAIQLLoss` and
:class:`FusedCQLLoss` (CQL(H), batched sampled-action term)."""

from disa_iql.losses.cql import FusedCQLLoss
from disa_iql.losses.disa_iql import DiSAIQLLoss
from disa_iql.losses.iql import FusedIQLLoss

__all__ = ["DiSAIQLLoss", "FusedCQLLoss", "FusedIQLLoss"]
