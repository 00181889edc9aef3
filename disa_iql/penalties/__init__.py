"""Pluggable uncertainty penalties for DiSA-IQL (one module per kind, one registry).

Each module holds a penalty's ``Config`` dataclass (its hyperparameters and defaults, the
Hydra schema of ``penalty=<name>``) and its :class:`Penalty` class. Importing this package
registers the built-in kinds: ``none``, ``count``, ``tv``, ``kl``, ``chi2``,
``wasserstein`` and ``ensemble``. Register your own with :func:`register_penalty`
(``docs/extending.md``).
"""

from disa_iql.penalties.base import Penalty, PenaltyConfig, PenaltyInputs
from disa_iql.penalties.chi2 import Chi2Penalty, Chi2PenaltyConfig
from disa_iql.penalties.count import CountPenalty, CountPenaltyConfig
from disa_iql.penalties.ensemble import EnsemblePenalty, EnsemblePenaltyConfig
from disa_iql.penalties.kl import KLPenalty, KLPenaltyConfig
from disa_iql.penalties.none import NonePenaltyConfig, NoPenalty
from disa_iql.penalties.registry import (
    PENALTY_REGISTRY,
    available_penalties,
    make_penalty,
    penalty_class,
    register_penalty,
)
from disa_iql.penalties.tv import TVPenalty, TVPenaltyConfig
from disa_iql.penalties.wasserstein import WassersteinPenalty, WassersteinPenaltyConfig

__all__ = [
    "PENALTY_REGISTRY",
    "Chi2Penalty",
    "Chi2PenaltyConfig",
    "CountPenalty",
    "CountPenaltyConfig",
    "EnsemblePenalty",
    "EnsemblePenaltyConfig",
    "KLPenalty",
    "KLPenaltyConfig",
    "NoPenalty",
    "NonePenaltyConfig",
    "Penalty",
    "PenaltyConfig",
    "PenaltyInputs",
    "TVPenalty",
    "TVPenaltyConfig",
    "WassersteinPenalty",
    "WassersteinPenaltyConfig",
    "available_penalties",
    "make_penalty",
    "penalty_class",
    "register_penalty",
]
