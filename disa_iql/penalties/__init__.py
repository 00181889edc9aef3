"""Pluggable uncertainty penalties for DiSA-IQL (one module per kind, one registry).

Importing this package registers the built-in kinds: ``none``, ``count``, ``tv``, ``kl``,
``chi2`` and ``wasserstein``. Register your own with :func:`register_penalty`.
"""

from disa_iql.penalties.base import Penalty, PenaltyInputs
from disa_iql.penalties.chi2 import Chi2Penalty
from disa_iql.penalties.count import CountPenalty
from disa_iql.penalties.kl import KLPenalty
from disa_iql.penalties.none import NoPenalty
from disa_iql.penalties.registry import (
    PENALTY_REGISTRY,
    available_penalties,
    make_penalty,
    register_penalty,
)
from disa_iql.penalties.tv import TVPenalty
from disa_iql.penalties.wasserstein import WassersteinPenalty

__all__ = [
    "PENALTY_REGISTRY",
    "Chi2Penalty",
    "CountPenalty",
    "KLPenalty",
    "NoPenalty",
    "Penalty",
    "PenaltyInputs",
    "TVPenalty",
    "WassersteinPenalty",
    "available_penalties",
    "make_penalty",
    "register_penalty",
]
