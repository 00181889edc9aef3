"""The uncertainty-penalty interface used by :class:`disa_iql.losses.DiSAIQLLoss`.

A penalty returns the *shape* ``P(s, a) / alpha_t`` for every sample of a batch; the loss
multiplies it by the annealed ``alpha_t`` and detaches it. ``alpha_0`` lives on the penalty
because every kind has its own units (reward units for ``count``, value units for the
divergence kinds).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torch import Tensor, nn


@dataclass
class PenaltyInputs:
    """What a penalty may read, all detached, for a batch of B transitions.

    Attributes:
        count: visitation count N(s, a), shape ``[B]`` (None if no kind asked for it).
        next_value: V(s') under the current value network, shape ``[B]``.
        next_value_grad: gradient of V(s') w.r.t. s', shape ``[B, obs_dim]``; only filled for
            penalties with ``requires_value_grad = True``.
    """

    count: Tensor | None
    next_value: Tensor
    next_value_grad: Tensor | None = None


class Penalty(nn.Module):
    """Base class: subclass, set the class flags and implement :meth:`forward`.

    Args:
        alpha_0: initial penalty weight; the loss anneals it linearly to 0.
    """

    requires_count: ClassVar[bool] = True
    requires_value_grad: ClassVar[bool] = False

    def __init__(self, alpha_0: float) -> None:
        super().__init__()
        if alpha_0 < 0:
            raise ValueError(f"alpha_0 must be >= 0, got {alpha_0}")
        self.alpha_0 = float(alpha_0)

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        """Return ``P / alpha_t`` with shape ``[B]``."""
        raise NotImplementedError

    @staticmethod
    def clamped_count(inputs: PenaltyInputs) -> Tensor:
        """N(s, a) clamped to ``>= 1`` (unseen or missing bins count as one visit)."""
        if inputs.count is None:
            raise ValueError("this penalty needs visitation counts: add VisitCountTransform")
        return inputs.count.clamp_min(1.0)


class DivergenceDualPenalty(Penalty):
    """First-order dual of a divergence ball around the sampled next state, in value units.

    P / alpha_t = sqrt(radius_factor * rho(N)) std_batch V(s'), rho(N) = min(rho_max, c / N);
    subclasses set ``radius_factor`` (2 for KL, 1 for chi-square).

    Args:
        alpha_0: initial weight (dimensionless; P is in value units).
        c: radius scale.
        rho_max: largest radius.
    """

    radius_factor: ClassVar[float] = 1.0

    def __init__(self, alpha_0: float = 1.0, c: float = 0.1, rho_max: float = 1.0) -> None:
        super().__init__(alpha_0)
        self.c = c
        self.rho_max = rho_max

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        rho = inverse_power_radius(self.clamped_count(inputs), self.c, 1.0, self.rho_max)
        return (self.radius_factor * rho).sqrt() * batch_std(inputs.next_value)


def inverse_power_radius(count: Tensor, c: float, power: float, max_value: float) -> Tensor:
    """Uncertainty radius ``min(max_value, c / N**power)`` shrinking with the count N."""
    return (c / count.pow(power)).clamp_max(max_value)


def batch_std(values: Tensor) -> Tensor:
    """Population standard deviation over the batch (scalar, ``correction=0``)."""
    return values.std(correction=0)


__all__ = [
    "DivergenceDualPenalty",
    "Penalty",
    "PenaltyInputs",
    "batch_std",
    "inverse_power_radius",
]
