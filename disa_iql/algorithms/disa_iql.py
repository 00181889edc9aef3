"""DiSA-IQL: IQL with a pluggable, annealed uncertainty penalty (``DiSAIQLLoss``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from disa_iql.algorithms.base import Algorithm, register_algorithm
from disa_iql.algorithms.iql import IQLConfig, build_iql_loss
from disa_iql.losses import AlphaSchedule, DiSAIQLLoss
from disa_iql.penalties import CountPenaltyConfig, PenaltyConfig, penalty_class
from disa_iql.validation import AT_LEAST_ONE, Bound


@dataclass
class DiSAIQLConfig(IQLConfig):
    """IQL's fields plus the penalty (``penalty=<name>`` on the command line; the paper's
    ``count`` by default, its hyperparameters in the penalty's own config)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"alpha_horizon": AT_LEAST_ONE}

    name: str = "disa_iql"
    penalty: PenaltyConfig = field(default_factory=CountPenaltyConfig)
    # T_max of alpha_t = alpha_0 max(0, 1 - t / T_max), gradient steps; None: the run's
    # total_steps (alpha reaches 0 at the end); the authors' code uses 1e6
    # (docs/design.md section 8.1)
    alpha_horizon: int | None = None


def build_disa_iql(cfg: DiSAIQLConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """DiSA-IQL with the penalty of ``cfg.penalty`` (its config dataclass); alpha_t anneals
    over ``alpha_horizon`` (default: ``total_steps``) gradient steps, stepped by
    :class:`~disa_iql.losses.AlphaSchedule` after the target update; a penalty's own networks
    are trained with the others (:func:`add_penalty_networks`)."""
    penalty = penalty_class(cfg.penalty.name)(cfg.penalty)
    horizon = cfg.alpha_horizon or cfg.total_steps
    algo = build_iql_loss(cfg, obs_dim, act_dim, DiSAIQLLoss, penalty=penalty, total_steps=horizon)
    algo.schedules = (*algo.schedules, AlphaSchedule(algo.loss))
    add_penalty_networks(algo, cfg.lr_qvalue)
    return algo


def add_penalty_networks(algo: Algorithm, lr: float) -> None:
    """Train the penalty's own networks (the ``ensemble`` kind's critics), if it has any:
    their parameters as the Adam group ``penalty`` at ``lr`` (the critics' ``lr_qvalue``)
    and, in the sequential update order, their ``loss_*`` terms stepped first."""
    penalty = algo.loss.penalty
    params = list(penalty.parameters())
    if not params:
        return
    algo.optimizer.add_param_group({"params": params, "lr": lr, "name": "penalty"})
    if algo.sequential_terms:
        algo.sequential_terms = (*penalty.loss_terms, *algo.sequential_terms)


SPEC = register_algorithm(DiSAIQLConfig, build_disa_iql, label="DiSA-IQL", color="tab:red")
