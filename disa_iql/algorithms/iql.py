"""Implicit Q-learning (TorchRL ``IQLLoss`` semantics, one pass: ``FusedIQLLoss``)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, ClassVar

from torchrl.objectives import SoftUpdate

from disa_iql.algorithms.base import Algorithm, CriticConfig, adam, register_algorithm
from disa_iql.losses import FusedIQLLoss
from disa_iql.networks import NetworkConfig, make_actor, make_qvalue, make_value
from disa_iql.validation import OPEN_UNIT, POSITIVE, Bound


class QEstimate(Enum):
    """The Q(s, a) of the V loss and the actor's advantage (docs/design.md section 8.1)."""

    min_target = "min_target"  # min over the target ensemble (IQL, TorchRL)
    mean_online = "mean_online"  # mean of the online ensemble (the authors' DiSA-IQL)


class QValueFit(Enum):
    """What the Q loss regresses on the target (docs/design.md section 8.1)."""

    per_member = "per_member"  # every ensemble member (IQL, TorchRL)
    ensemble_mean = "ensemble_mean"  # the ensemble mean (the authors' DiSA-IQL)


class UpdateOrder(Enum):
    """How one gradient step updates the three networks (docs/design.md section 8.1)."""

    joint = "joint"  # one pass, the three losses stepped together (IQL, TorchRL)
    sequential = "sequential"  # Q, then V on the new Q, then the actor on both (the authors')


@dataclass
class IQLConfig(CriticConfig):
    """docs/design.md section 5.5: expectile 0.7, inverse temperature 3, Adam 1e-4."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_value": POSITIVE,
        "expectile": OPEN_UNIT,
        "temperature": POSITIVE,
    }

    name: str = "iql"
    lr_value: float = 1e-4
    expectile: float = 0.7
    temperature: float = 3.0  # inverse temperature beta; exp-advantage clipped at 100
    q_estimate: QEstimate = QEstimate.min_target
    qvalue_fit: QValueFit = QValueFit.per_member
    update_order: UpdateOrder = UpdateOrder.joint


def build_iql_loss(
    cfg: IQLConfig,
    obs_dim: int,
    act_dim: int,
    loss_cls: type[FusedIQLLoss] = FusedIQLLoss,
    **loss_kwargs: Any,
) -> Algorithm:
    """An IQL-family algorithm: ``loss_cls`` (FusedIQLLoss or a subclass, built with
    ``loss_kwargs`` too) on fresh networks, one Adam group per network, a target updater."""
    nets = NetworkConfig.of_algo(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = loss_cls(
        actor,
        make_qvalue(obs_dim, act_dim, nets),
        make_value(obs_dim, nets),
        num_qvalue_nets=cfg.num_qvalue_nets,
        loss_function=cfg.loss_function,
        temperature=cfg.temperature,
        expectile=cfg.expectile,
        q_estimate=cfg.q_estimate.name,
        qvalue_fit=cfg.qvalue_fit.name,
        **loss_kwargs,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    optimizer = adam(loss, cfg, "actor", "qvalue", "value")
    sequential = cfg.update_order is UpdateOrder.sequential
    terms = ("loss_qvalue", "loss_value", "loss_actor") if sequential else ()
    return Algorithm(
        cfg.name,
        loss,
        optimizer,
        actor,
        (SoftUpdate(loss, tau=cfg.tau),),
        sequential_terms=terms,
        stackable=True,
    )


def build_iql(cfg: IQLConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """IQL (torchrl IQLLoss semantics, computed in one pass by FusedIQLLoss)."""
    return build_iql_loss(cfg, obs_dim, act_dim)


SPEC = register_algorithm(IQLConfig, build_iql, label="IQL", color="tab:green")
