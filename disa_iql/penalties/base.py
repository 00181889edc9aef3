"""The uncertainty-penalty interface used by :class:`disa_iql.losses.DiSAIQLLoss`.

A penalty returns the *shape* ``P(s, a) / alpha_t`` for every sample of a batch; the loss
multiplies it by the annealed ``alpha_t`` and detaches it. ``alpha_0`` lives on the penalty
because every kind has its own units (reward units for ``count``, value units for the
divergence kinds).

A penalty may hold networks of its own (``requires_critics``: the ``ensemble`` kind's K
critics): the loss hands it a factory of fresh critics of its own Q architecture
(:meth:`Penalty.build_networks`), and :meth:`Penalty.terms` returns, beside the shape, the
``loss_*`` terms that train them; the algorithm optimises those with its own terms (an Adam
group ``penalty``), and they are part of the loss's ``state_dict`` (checkpointed).

Each kind is a :class:`Penalty` subclass with a ``Config`` dataclass (a
:class:`PenaltyConfig`): the dataclass holds the hyperparameters and their defaults (written
once), and is the Hydra schema of ``penalty=<name>``. ``Penalty(**overrides)`` starts from the
defaults, ``Penalty(config)`` takes a whole config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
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
        qvalue_input: the critics' input at the batch's pairs, ``cat([s, a])``
            ``[B, obs_dim + A]`` (the pairs the count scores); and
        td_target: IQL's TD target ``r + gamma (1 - d) V(s')`` without penalty, ``[B]``
            (value units); both only filled for penalties with ``requires_critics = True``.
    """

    count: Tensor | None
    next_value: Tensor
    next_value_grad: Tensor | None = None
    qvalue_input: Tensor | None = None
    td_target: Tensor | None = None


class Penalty(nn.Module):
    """Base class: subclass, set ``Config`` and the class flags, implement :meth:`forward`.

    Args:
        config: the hyperparameters (default: ``Config()``).
        **overrides: fields of ``config`` to replace, e.g. ``CountPenalty(alpha_0=0.3)``.
    """

    Config: ClassVar[type[PenaltyConfig]] = PenaltyConfig
    requires_count: ClassVar[bool] = True
    requires_value_grad: ClassVar[bool] = False
    #: holds networks of its own: :meth:`build_networks` is called once by the loss, and
    #: ``inputs.qvalue_input`` / ``inputs.td_target`` are filled
    requires_critics: ClassVar[bool] = False
    #: the ``loss_*`` keys :meth:`terms` returns (one optimiser step each, first, when the
    #: algorithm's update order is sequential)
    loss_terms: ClassVar[tuple[str, ...]] = ()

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

    def build_networks(self, make_critic: Callable[[], nn.Module]) -> None:
        """Build the penalty's own networks (``requires_critics``); ``make_critic()`` returns
        a freshly initialised critic of the loss's Q architecture (``cat([s, a]) -> [.., 1]``).
        The default builds nothing."""

    def terms(self, inputs: PenaltyInputs) -> tuple[Tensor, dict[str, Tensor]]:
        """``P / alpha_t`` ``[B]`` (the loss detaches it) and the penalty's own per-sample
        terms ``{key: [B]}``: ``loss_*`` (differentiable, batch-reduced and optimised by
        the loss) and logged diagnostics (batch-averaged). The default: ``forward``, none."""
        return self(inputs), {}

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
