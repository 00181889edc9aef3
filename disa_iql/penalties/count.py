"""``count``: the paper's count-based penalty, in reward units."""

from __future__ import annotations

import math

from torch import Tensor

from disa_iql.penalties.base import Penalty, PenaltyInputs
from disa_iql.penalties.registry import register_penalty


@register_penalty("count")
class CountPenalty(Penalty):
    """P / alpha_t = min(ln N / N, ln|S|), N clamped to >= 1 (paper; 0 at N = 1).

    With ``log1p=True``: min(ln(1 + N) / N, ln|S|), a documented deviation that is largest at
    N = 1 and decreasing in N everywhere (the paper's form rises until N = e, then decreases).

    Args:
        alpha_0: initial weight (reward units), 0.1 in the paper.
        num_states: |S| of the clip; ln N / N <= 1/e, so the clip only binds for |S| <= 2.
        log1p: use the ``log1p`` variant.
    """

    def __init__(self, alpha_0: float = 0.1, num_states: float = 1e6, log1p: bool = False):
        super().__init__(alpha_0)
        if num_states <= 1:
            raise ValueError(f"num_states must be > 1, got {num_states}")
        self.log_num_states = math.log(num_states)
        self.log1p = log1p

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        n = self.clamped_count(inputs)
        numerator = n.log1p() if self.log1p else n.log()
        return (numerator / n).clamp_max(self.log_num_states)
