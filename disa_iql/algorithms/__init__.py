"""Offline algorithms: one module each (config dataclass, builder, label and colour), one
registry (:mod:`disa_iql.algorithms.base`).

Importing this package registers the built-ins in the paper's column order: ``bc``, ``cql``,
``iql``, ``disa_iql`` (``disa_iql`` imports ``iql`` first), then ``td3_bc``. Add your own with
:func:`register_algorithm` (``docs/extending.md``).
"""

from disa_iql.algorithms import bc, cql, disa_iql, iql, td3_bc  # noqa: F401  (registration order above)
from disa_iql.algorithms.base import (
    ALGORITHMS,
    AlgoConfig,
    Algorithm,
    AlgorithmSpec,
    CriticConfig,
    PolicyHead,
    adam,
    algo_config,
    algo_label,
    algorithm_spec,
    make_algorithm,
    register_algorithm,
    require_policy_head,
    run_tag,
)
from disa_iql.algorithms.bc import BCConfig
from disa_iql.algorithms.cql import CQLConfig
from disa_iql.algorithms.disa_iql import DiSAIQLConfig
from disa_iql.algorithms.iql import IQLConfig
from disa_iql.algorithms.td3_bc import TD3BCConfig

__all__ = [
    "ALGORITHMS",
    "AlgoConfig",
    "Algorithm",
    "AlgorithmSpec",
    "BCConfig",
    "CQLConfig",
    "CriticConfig",
    "DiSAIQLConfig",
    "IQLConfig",
    "PolicyHead",
    "TD3BCConfig",
    "adam",
    "algo_config",
    "algo_label",
    "algorithm_spec",
    "make_algorithm",
    "register_algorithm",
    "require_policy_head",
    "run_tag",
]
