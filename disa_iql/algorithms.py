"""Algorithm registry: a config name -> loss, optimiser, target updater and evaluation policy.

Every algorithm is built from the same network builders (:mod:`disa_iql.networks`). One Adam
(``fused=True``: one kernel per step, CPU included) holds a parameter group per network with
that network's learning rate: the losses of each network only reach that network, so this
equals one optimiser per network.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import BCLoss, LossModule, SoftUpdate

from disa_iql.losses import DiSAIQLLoss, FusedCQLLoss, FusedIQLLoss
from disa_iql.networks import (
    PROBABILISTIC_HEADS,
    NetworkConfig,
    action_spec,
    make_actor,
    make_qvalue,
    make_value,
)
from disa_iql.penalties import make_penalty


class DeterministicPolicy(nn.Module):
    """Evaluation policy: the actor in deterministic mode (the head's evaluation action, see
    :mod:`disa_iql.networks`)."""

    def __init__(self, actor: TensorDictModuleBase) -> None:
        super().__init__()
        self.actor = actor

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)


@dataclass
class Algorithm:
    """Everything a training loop needs for one offline algorithm."""

    name: str
    loss: LossModule
    optimizer: torch.optim.Optimizer
    target_updater: SoftUpdate | None
    policy: DeterministicPolicy
    #: ``loss_*`` terms that are logged but not optimised (e.g. CQL's BC warm-start term)
    logged_only: frozenset[str] = frozenset()

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on the sum of the ``loss_*`` terms; returns them detached."""
        out = self.loss(batch)
        total = sum(
            value
            for key, value in out.items()
            if key.startswith("loss_") and key not in self.logged_only
        )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        if self.target_updater is not None:
            self.target_updater.step()
        return out.detach()


Builder = Callable[[Mapping[str, Any], int, int, Mapping[str, Any] | None], Algorithm]
ALGORITHM_REGISTRY: dict[str, Builder] = {}


def register_algorithm(name: str) -> Callable[[Builder], Builder]:
    """Decorator: make a builder ``(algo_cfg, obs_dim, act_dim, penalty_cfg) -> Algorithm``
    selectable as ``algo=<name>``."""

    def decorator(builder: Builder) -> Builder:
        ALGORITHM_REGISTRY[name] = builder
        return builder

    return decorator


def make_algorithm(
    cfg: Mapping[str, Any],
    obs_dim: int,
    act_dim: int,
    penalty_cfg: Mapping[str, Any] | None = None,
) -> Algorithm:
    """Build the algorithm named ``cfg["name"]`` (an ``algo`` config group entry)."""
    try:
        builder = ALGORITHM_REGISTRY[cfg["name"]]
    except KeyError:
        raise KeyError(
            f"unknown algorithm {cfg['name']!r}; valid: {', '.join(sorted(ALGORITHM_REGISTRY))}"
        ) from None
    return builder(cfg, obs_dim, act_dim, penalty_cfg)


def _adam(groups: Mapping[str, tuple[nn.Module | list, float]]) -> torch.optim.Adam:
    params = []
    for name, (params_of, lr) in groups.items():
        tensors = list(params_of.parameters()) if isinstance(params_of, nn.Module) else params_of
        params.append({"params": tensors, "lr": lr, "name": name})
    return torch.optim.Adam(params, fused=True)


def _networks(cfg: Mapping[str, Any]) -> NetworkConfig:
    """Network sizes and policy head of an algo config (checkpoints from before the policy
    heads have no ``policy_head``: their actors were ``tanh_normal``)."""
    head = cfg.get("policy_head", "tanh_normal")
    head = getattr(head, "name", head)  # a PolicyHead enum or its name
    return NetworkConfig(hidden_sizes=tuple(cfg["hidden_sizes"]), head=head)


@register_algorithm("bc")
def build_bc(cfg, obs_dim, act_dim, penalty_cfg=None) -> Algorithm:
    """Behaviour cloning: MSE to the dataset actions with the ``deterministic`` head (TorchRL
    BCLoss ``loss_function="l2"``: mean over batch and action dimensions), negative
    log-likelihood with a probabilistic head."""
    nets = _networks(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = BCLoss(actor, loss_function=None if nets.head in PROBABILISTIC_HEADS else "l2")
    optimizer = _adam({"actor": (loss.actor_network_params.values(True, True), cfg["lr_actor"])})
    return Algorithm("bc", loss, optimizer, None, DeterministicPolicy(actor))


@register_algorithm("cql")
def build_cql(cfg, obs_dim, act_dim, penalty_cfg=None) -> Algorithm:
    """Conservative Q-learning, CQL(H) (a torchrl CQLLoss subclass), with SAC's entropy
    temperature; ``precision`` is that of the sampled-action Q evaluations."""
    nets = _networks(cfg)
    if nets.head != "tanh_normal":
        raise ValueError(
            f"algo.policy_head={nets.head!r}: CQL needs the tanh_normal head (it samples "
            "policy actions in [-1, 1] with their density); set algo.policy_head=tanh_normal"
        )
    actor = make_actor(obs_dim, act_dim, nets)
    loss = FusedCQLLoss(
        actor,
        make_qvalue(obs_dim, act_dim, nets),
        loss_function=cfg["loss_function"],
        alpha_init=cfg["alpha_init"],
        fixed_alpha=cfg["fixed_alpha"],
        action_spec=action_spec(act_dim),
        temperature=cfg["temperature"],
        min_q_weight=cfg["min_q_weight"],
        num_random=cfg["num_random"],
        precision=cfg["precision"],
    )
    loss.make_value_estimator(gamma=cfg["gamma"])
    groups = {
        "actor": (list(loss.actor_network_params.values(True, True)), cfg["lr_actor"]),
        "qvalue": (list(loss.qvalue_network_params.values(True, True)), cfg["lr_qvalue"]),
    }
    if not cfg["fixed_alpha"]:
        groups["alpha"] = ([loss.log_alpha], cfg["lr_alpha"])
    updater = SoftUpdate(loss, tau=cfg["tau"])
    policy = DeterministicPolicy(actor)
    # loss_actor_bc is TorchRL's optional BC warm-start objective, not part of CQL's actor loss
    return Algorithm("cql", loss, _adam(groups), updater, policy, frozenset({"loss_actor_bc"}))


def _build_iql(cfg, obs_dim, act_dim, loss_cls: type[FusedIQLLoss], **loss_kwargs) -> Algorithm:
    nets = _networks(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = loss_cls(
        actor,
        make_qvalue(obs_dim, act_dim, nets),
        make_value(obs_dim, nets),
        num_qvalue_nets=cfg["num_qvalue_nets"],
        loss_function=cfg["loss_function"],
        temperature=cfg["temperature"],
        expectile=cfg["expectile"],
        **loss_kwargs,
    )
    loss.make_value_estimator(gamma=cfg["gamma"])
    groups = {
        "actor": (list(loss.actor_network_params.values(True, True)), cfg["lr_actor"]),
        "qvalue": (list(loss.qvalue_network_params.values(True, True)), cfg["lr_qvalue"]),
        "value": (list(loss.value_network_params.values(True, True)), cfg["lr_value"]),
    }
    updater = SoftUpdate(loss, tau=cfg["tau"])
    return Algorithm(cfg["name"], loss, _adam(groups), updater, DeterministicPolicy(actor))


@register_algorithm("iql")
def build_iql(cfg, obs_dim, act_dim, penalty_cfg=None) -> Algorithm:
    """IQL (torchrl IQLLoss semantics, computed in one pass by FusedIQLLoss)."""
    return _build_iql(cfg, obs_dim, act_dim, FusedIQLLoss)


@register_algorithm("disa_iql")
def build_disa_iql(cfg, obs_dim, act_dim, penalty_cfg=None) -> Algorithm:
    """DiSA-IQL with the penalty of the ``penalty`` config group (``count`` if absent)."""
    kwargs = dict(penalty_cfg or {"name": "count"})
    penalty = make_penalty(kwargs.pop("name"), **kwargs)
    return _build_iql(
        cfg, obs_dim, act_dim, DiSAIQLLoss, penalty=penalty, total_steps=cfg["total_steps"]
    )
