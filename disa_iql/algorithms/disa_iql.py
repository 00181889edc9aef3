"""DiSA-IQL: IQL with a pluggable, annealed uncertainty penalty (``DiSAIQLLoss``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from disa_iql.algorithms.base import Algorithm, register_algorithm
from disa_iql.algorithms.iql import IQLConfig, build_iql_loss
from disa_iql.losses import AlphaSchedule, DiSAIQLLoss
from disa_iql.penalties import CountPenaltyConfig, PenaltyConfig, make_penalty


@dataclass
class DiSAIQLConfig(IQLConfig):
    """IQL's fields plus the penalty (``penalty=<name>`` on the command line; the paper's
    ``count`` by default, its hyperparameters in the penalty's own config)."""

    name: str = "disa_iql"
    penalty: PenaltyConfig = field(default_factory=CountPenaltyConfig)


def build_disa_iql(cfg: Mapping[str, Any], obs_dim: int, act_dim: int) -> Algorithm:
    """DiSA-IQL with ``cfg["penalty"]``; alpha_t anneals over ``total_steps`` gradient steps,
    stepped by :class:`~disa_iql.losses.AlphaSchedule` after the target update."""
    kwargs = dict(cfg["penalty"])
    penalty = make_penalty(kwargs.pop("name"), **kwargs)
    algo = build_iql_loss(cfg, obs_dim, act_dim, DiSAIQLLoss, penalty=penalty,
                          total_steps=cfg["total_steps"])  # fmt: skip
    algo.schedules = (*algo.schedules, AlphaSchedule(algo.loss))
    return algo


SPEC = register_algorithm(DiSAIQLConfig, build_disa_iql, label="DiSA-IQL", color="tab:red")
