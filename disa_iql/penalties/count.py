"""``count``: the paper's count-based penalty, in reward units."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyConfig, PenaltyInputs
from disa_iql.penalties.registry import register_penalty
from disa_iql.validation import Bound


@dataclass
class CountPenaltyConfig(PenaltyConfig):
    """``alpha_0`` in reward units (0.1 in the paper); ``num_states``: |S| of the clip
    (ln N / N <= 1/e, so the clip only binds for |S| <= 2); ``log1p``: the variant below."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"num_states": Bound(1.0)}

    name: str = "count"
    alpha_0: float = 0.1
    num_states: float = 1e6
    log1p: bool = False


@register_penalty
class CountPenalty(Penalty):
    """P / alpha_t = min(ln N / N, ln|S|), N clamped to >= 1 (paper; 0 at N = 1).

    With ``log1p=True``: min(ln(1 + N) / N, ln|S|), a documented deviation that is largest at
    N = 1 and decreasing in N everywhere (the paper's form rises until N = e, then decreases).
    """

    Config = CountPenaltyConfig

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        n = self.clamped_count(inputs)
        numerator = n.log1p() if self.config.log1p else n.log()
        return (numerator / n).clamp_max(math.log(self.config.num_states))
