"""``none``: no penalty; DiSA-IQL reduces exactly to IQL."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyConfig, PenaltyInputs
from disa_iql.penalties.registry import register_penalty


@dataclass
class NonePenaltyConfig(PenaltyConfig):
    name: str = "none"
    alpha_0: float = 0.0


@register_penalty
class NoPenalty(Penalty):
    """P = 0 for every sample."""

    Config = NonePenaltyConfig
    requires_count = False

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        return torch.zeros_like(inputs.next_value)
