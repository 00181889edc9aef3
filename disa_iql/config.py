"""Structured (typed) Hydra configs for the ``algo`` and ``penalty`` config groups.

The YAML files in ``conf/algo/`` and ``conf/penalty/`` extend these schemas (their defaults
lists name ``<name>_schema``), so Hydra type-checks overrides such as ``algo.expectile=0.9``.
Importing this module registers the schemas in Hydra's ``ConfigStore``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar

from hydra.core.config_store import ConfigStore

from disa_iql.validation import (
    AT_LEAST_ONE,
    HALF_OPEN_UNIT,
    NON_NEGATIVE,
    OPEN_UNIT,
    POSITIVE,
    Bound,
)


class PolicyHead(Enum):
    """The actor heads of :mod:`disa_iql.networks` (a typo fails at composition)."""

    tanh_normal = "tanh_normal"
    gaussian_tanh_mean = "gaussian_tanh_mean"
    deterministic = "deterministic"


@dataclass
class AlgoConfig:
    """Fields shared by every algorithm. Learning rates are Adam's, per network."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "hidden_sizes": AT_LEAST_ONE, "lr_actor": POSITIVE, "total_steps": AT_LEAST_ONE,
    }  # fmt: skip

    name: str = "???"
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    # tanh_normal | gaussian_tanh_mean | deterministic (disa_iql.networks; docs/baselines.md)
    policy_head: PolicyHead = PolicyHead.gaussian_tanh_mean
    lr_actor: float = 1e-4
    total_steps: int = 60_000  # gradient steps of the run (T_max of DiSA's schedule)
    batch_size: int = 256


@dataclass
class BCConfig(AlgoConfig):
    """MSE regression with the ``deterministic`` head; NLL with a probabilistic one."""

    name: str = "bc"
    policy_head: PolicyHead = PolicyHead.deterministic


@dataclass
class CriticConfig(AlgoConfig):
    """Fields of the actor-critic algorithms."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_qvalue": POSITIVE, "gamma": HALF_OPEN_UNIT, "tau": HALF_OPEN_UNIT,
        "num_qvalue_nets": AT_LEAST_ONE,
    }  # fmt: skip

    lr_qvalue: float = 1e-4
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate of the target Q networks
    num_qvalue_nets: int = 2
    loss_function: str = "l2"


@dataclass
class CQLConfig(CriticConfig):
    """CQL samples policy actions for its log-sum-exp with their density: a bounded-support
    head is needed, so it keeps ``tanh_normal`` (as d3rlpy's and CORL's CQL do)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_alpha": POSITIVE, "min_q_weight": NON_NEGATIVE, "num_random": AT_LEAST_ONE,
        "temperature": POSITIVE, "alpha_init": POSITIVE,
    }  # fmt: skip

    name: str = "cql"
    policy_head: PolicyHead = PolicyHead.tanh_normal
    lr_actor: float = 3e-4
    lr_qvalue: float = 3e-4
    lr_alpha: float = 3e-4
    min_q_weight: float = 0.5  # conservative weight
    num_random: int = 50  # sampled actions per state and per source
    precision: str = "bf16"  # of the sampled-action Q evaluations: bf16 (AMX) or fp32
    temperature: float = 1.0
    alpha_init: float = 1.0
    fixed_alpha: bool = False


@dataclass
class IQLConfig(CriticConfig):
    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_value": POSITIVE, "expectile": OPEN_UNIT, "temperature": POSITIVE,
    }  # fmt: skip

    name: str = "iql"
    lr_value: float = 1e-4
    expectile: float = 0.7
    temperature: float = 3.0  # inverse temperature beta; exp-advantage clipped at 100


@dataclass
class DiSAIQLConfig(IQLConfig):
    name: str = "disa_iql"


@dataclass
class PenaltyConfig:
    """``name`` selects the registered penalty; the other fields are its keyword arguments."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"alpha_0": NON_NEGATIVE}

    name: str = "???"
    alpha_0: float = 0.1


@dataclass
class NonePenaltyConfig(PenaltyConfig):
    name: str = "none"
    alpha_0: float = 0.0


@dataclass
class CountPenaltyConfig(PenaltyConfig):
    BOUNDS: ClassVar[dict[str, Bound]] = {"num_states": POSITIVE}

    name: str = "count"
    alpha_0: float = 0.1
    num_states: float = 1e6
    log1p: bool = False


@dataclass
class TVPenaltyConfig(PenaltyConfig):
    BOUNDS: ClassVar[dict[str, Bound]] = {"c": NON_NEGATIVE}

    name: str = "tv"
    alpha_0: float = 1.0
    c: float = 0.5


@dataclass
class DivergenceDualPenaltyConfig(PenaltyConfig):
    """Shared fields of the KL and chi-square duals (``DivergenceDualPenalty``)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"c": NON_NEGATIVE, "rho_max": POSITIVE}

    alpha_0: float = 1.0
    c: float = 0.1
    rho_max: float = 1.0


@dataclass
class KLPenaltyConfig(DivergenceDualPenaltyConfig):
    name: str = "kl"


@dataclass
class Chi2PenaltyConfig(DivergenceDualPenaltyConfig):
    name: str = "chi2"


@dataclass
class WassersteinPenaltyConfig(PenaltyConfig):
    BOUNDS: ClassVar[dict[str, Bound]] = {"c": NON_NEGATIVE}

    name: str = "wasserstein"
    alpha_0: float = 1.0
    c: float = 0.05


ALGO_SCHEMAS: dict[str, type[AlgoConfig]] = {
    "bc": BCConfig,
    "cql": CQLConfig,
    "iql": IQLConfig,
    "disa_iql": DiSAIQLConfig,
}
PENALTY_SCHEMAS: dict[str, type[PenaltyConfig]] = {
    "none": NonePenaltyConfig,
    "count": CountPenaltyConfig,
    "tv": TVPenaltyConfig,
    "kl": KLPenaltyConfig,
    "chi2": Chi2PenaltyConfig,
    "wasserstein": WassersteinPenaltyConfig,
}


def register_configs() -> None:
    """Store every schema as ``algo/<name>_schema`` and ``penalty/<name>_schema``."""
    cs = ConfigStore.instance()
    for name, node in ALGO_SCHEMAS.items():
        cs.store(group="algo", name=f"{name}_schema", node=node)
    for name, node in PENALTY_SCHEMAS.items():
        cs.store(group="penalty", name=f"{name}_schema", node=node)


register_configs()
