"""``none``: no penalty; DiSA-IQL reduces exactly to IQL."""

from __future__ import annotations

import torch
from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs
from disa_iql.penalties.registry import register_penalty


@register_penalty("none")
class NoPenalty(Penalty):
    """P = 0 for every sample."""

    requires_count = False

    def __init__(self, alpha_0: float = 0.0) -> None:
        super().__init__(alpha_0)

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        return torch.zeros_like(inputs.next_value)
