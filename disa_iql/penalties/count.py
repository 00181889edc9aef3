"""``count``: the paper's count-based penalty, in reward units."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from disa_iql.errors import ConfigError
from disa_iql.penalties.base import Penalty, PenaltyConfig, PenaltyInputs
from disa_iql.penalties.registry import register_penalty
from disa_iql.validation import Bound


@dataclass
class CountPenaltyConfig(PenaltyConfig):
    """``alpha_0`` in reward units (0.1 in the paper); ``num_states``: |S| of the clip
    (ln N / N <= 1/e, so the clip binds only for |S| < e^(1/e), about 1.44); ``log1p``,
    ``kl_form`` and ``unit_counts``: the variants below (the last two are the authors'
    released code, docs/design.md section 8.1)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"num_states": Bound(1.0)}

    name: str = "count"
    alpha_0: float = 0.1
    num_states: float = 1e6
    log1p: bool = False
    kl_form: bool = False
    unit_counts: bool = False


@register_penalty
class CountPenalty(Penalty):
    """P / alpha_t = min(ln N / N, ln|S|), N clamped to >= 1 (paper; 0 at N = 1).

    With ``log1p=True``: min(ln(1 + N) / N, ln|S|), a documented deviation that is largest at
    N = 1 and decreasing in N everywhere (the paper's form rises until N = e, then decreases).
    With ``kl_form=True``: sqrt(2 / (N + 1)), the "KL" set of the authors' ``RobustIQLImpl``.
    With ``unit_counts=True`` every N is 1, as in that code (``counts = torch.ones_like``):
    with ``kl_form`` the penalty is then the constant alpha_t, and no counts are read.
    """

    Config = CountPenaltyConfig

    def __init__(self, config: CountPenaltyConfig | None = None, **overrides) -> None:
        super().__init__(config, **overrides)
        if self.config.log1p and self.config.kl_form:
            raise ConfigError("penalty count: log1p and kl_form are two forms; set one of them")

    @property
    def requires_count(self) -> bool:  # type: ignore[override]
        return not self.config.unit_counts

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        if self.config.unit_counts:
            n = torch.ones_like(inputs.next_value)
        else:
            n = self.clamped_count(inputs)
        if self.config.kl_form:
            return (2.0 / (n + 1.0)).sqrt()
        numerator = n.log1p() if self.config.log1p else n.log()
        return (numerator / n).clamp_max(math.log(self.config.num_states))
