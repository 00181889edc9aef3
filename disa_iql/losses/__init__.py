"""Loss modules: :class:`AnnotatedBCLoss` (TorchRL's BCLoss, annotated), :class:`FusedIQLLoss`
(IQL, one pass), :class:`DiSAIQLLoss` with its :class:`AlphaSchedule`, and
:class:`FusedCQLLoss` (CQL(H), batched sampled-action term)."""

from disa_iql.losses.bc import AnnotatedBCLoss
from disa_iql.losses.cql import FusedCQLLoss
from disa_iql.losses.disa_iql import AlphaSchedule, DiSAIQLLoss
from disa_iql.losses.iql import FusedIQLLoss

__all__ = ["AlphaSchedule", "AnnotatedBCLoss", "DiSAIQLLoss", "FusedCQLLoss", "FusedIQLLoss"]
