"""Loss modules: :class:`AnnotatedBCLoss` (TorchRL's BCLoss, annotated), :class:`FusedIQLLoss`
(IQL, one pass), :class:`DiSAIQLLoss` with its :class:`AlphaSchedule`, and
:class:`FusedCQLLoss` (CQL(H), batched sampled-action term) and :class:`FusedTD3BCLoss`
(TD3+BC, lean)."""

from disa_iql.losses.bc import AnnotatedBCLoss
from disa_iql.losses.cql import FusedCQLLoss
from disa_iql.losses.disa_iql import AlphaSchedule, DiSAIQLLoss
from disa_iql.losses.iql import FusedIQLLoss
from disa_iql.losses.td3_bc import FusedTD3BCLoss

__all__ = [
    "AlphaSchedule",
    "AnnotatedBCLoss",
    "DiSAIQLLoss",
    "FusedCQLLoss",
    "FusedIQLLoss",
    "FusedTD3BCLoss",
]
