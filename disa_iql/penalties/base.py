"""The uncertainty-penalty interface used by :class:`disa_iql.losses.DiSAIQLLoss`.

A penalty returns the *shape* ``P(s, a) / alpha_t`` for every sample of a batch; the loss
multiplies it by the annealed ``alpha_t`` and detaches it. ``alpha_0`` lives on the penalty
because every kind has its own units (reward units for ``count``, value units for the
divergence kinds).

Each kind is a :class:`Penalty` subclass with a ``Config`` dataclass (a
:class:`PenaltyConfig`): the dataclass holds the hyperparameters and their defaults (written
once), and is the Hydra schema of ``penalty=<name>``. ``Penalty(**overrides)`` starts from the
defaults, ``Penalty(config)`` takes a whole config.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar

from omegaconf import OmegaConf
from torch import Tensor, nn

from disa_iql.validation import NON_NEGATIVE, POSITIVE, Bound, check_node


@dataclass
class PenaltyConfig:
    """``name`` selects the registered penalty; the other fields are its hyperparameters."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"alpha_0": NON_NEGATIVE}

    name: str = "???"
    alpha_0: float = 0.1  # initial weight alpha_0 (units: the penalty kind's)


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
    """Base class: subclass, set ``Config`` and the class flags, implement :meth:`forward`.

    Args:
        config: the hyperparameters (default: ``Config()``).
        **overrides: fields of ``config`` to replace, e.g. ``CountPenalty(alpha_0=0.3)``.
    """

    Config: ClassVar[type[PenaltyConfig]] = PenaltyConfig
    requires_count: ClassVar[bool] = True
    requires_value_grad: ClassVar[bool] = False

    def __init__(self, config: PenaltyConfig | None = None, **overrides: Any) -> None:
        super().__init__()
        config = dataclasses.replace(config or self.Config(), **overrides)
        check_node("penalty", OmegaConf.structured(config))  # the schema's BOUNDS
        self.config = config

    @property
    def alpha_0(self) -> float:
        """Initial weight alpha_0; the loss anneals it linearly to 0."""
        return float(self.config.alpha_0)

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        """Return ``P / alpha_t`` with shape ``[B]``."""
        raise NotImplementedError

    @staticmethod
    def clamped_count(inputs: PenaltyInputs) -> Tensor:
        """N(s, a) clamped to ``>= 1`` (unseen or missing bins count as one visit)."""
        if inputs.count is None:
            raise ValueError(
                "this penalty needs visitation counts N(s, a): the training app stores them "
                "in a `visit_count` column; with a buffer of your own, add "
                "disa_iql.counts.VisitCountTransform"
            )
        return inputs.count.clamp_min(1.0)


@dataclass
class RadiusPenaltyConfig(PenaltyConfig):
    """Fields of the penalties in value units with an uncertainty-radius scale ``c``
    (tv, kl, chi2, wasserstein): ``alpha_0`` is dimensionless."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"c": NON_NEGATIVE}

    alpha_0: float = 1.0
    c: float = 0.1


@dataclass
class DivergenceDualConfig(RadiusPenaltyConfig):
    """Shared fields of the KL and chi-square duals (``rho_max``: largest radius)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"rho_max": POSITIVE}

    rho_max: float = 1.0


class DivergenceDualPenalty(Penalty):
    """First-order dual of a divergence ball around the sampled next state, in value units.

    P / alpha_t = sqrt(radius_factor * rho(N)) std_batch V(s'), rho(N) = min(rho_max, c / N);
    subclasses set ``radius_factor`` (2 for KL, 1 for chi-square) and ``Config``.
    """

    radius_factor: ClassVar[float] = 1.0

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        c, rho_max = self.config.c, self.config.rho_max
        rho = inverse_power_radius(self.clamped_count(inputs), c, 1.0, rho_max)
        return (self.radius_factor * rho).sqrt() * batch_std(inputs.next_value)


def inverse_power_radius(count: Tensor, c: float, power: float, max_value: float) -> Tensor:
    """Uncertainty radius ``min(max_value, c / N**power)`` shrinking with the count N."""
    return (c / count.pow(power)).clamp_max(max_value)


def batch_std(values: Tensor) -> Tensor:
    """Population standard deviation over the batch (scalar, ``correction=0``)."""
    return values.std(correction=0)


__all__ = [
    "DivergenceDualConfig",
    "DivergenceDualPenalty",
    "Penalty",
    "PenaltyConfig",
    "PenaltyInputs",
    "RadiusPenaltyConfig",
    "batch_std",
    "inverse_power_radius",
]
