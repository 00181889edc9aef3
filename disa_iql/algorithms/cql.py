"""Conservative Q-learning, CQL(H) (a TorchRL ``CQLLoss`` subclass)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torchrl.objectives import SoftUpdate

from disa_iql.algorithms.base import (
    Algorithm,
    CriticConfig,
    PolicyHead,
    adam,
    register_algorithm,
    require_policy_head,
)
from disa_iql.losses import FusedCQLLoss
from disa_iql.networks import NetworkConfig, action_spec, make_actor, make_qvalue
from disa_iql.validation import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, Bound


@dataclass
class CQLConfig(CriticConfig):
    """docs/design.md section 5.5: conservative weight 0.5, 50 sampled actions. CQL samples policy
    actions for its log-sum-exp with their density: a bounded-support head is needed, so it
    keeps ``tanh_normal`` (as d3rlpy's and CORL's CQL do)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_alpha": POSITIVE,
        "min_q_weight": NON_NEGATIVE,
        "num_random": AT_LEAST_ONE,
        "temperature": POSITIVE,
        "alpha_init": POSITIVE,
        "lr_alpha_prime": POSITIVE,
    }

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
    # the authors' CQL (docs/design.md section 8.2; docs/protocol.md): the target
    # max_j min_i Q'_i(s', a_j) over num_random actions a_j ~ pi(.|s'), without the entropy
    # term ...
    max_q_backup: bool = False
    # ... and the conservative term scaled by a Lagrange multiplier alpha' (from 1) that
    # ascends on w max(0, gap - lagrange_threshold), so with threshold 0 it only grows
    with_lagrange: bool = False
    lagrange_threshold: float = 0.0
    lr_alpha_prime: float = 3e-4


def build_cql(cfg: CQLConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """CQL(H) with SAC's entropy temperature; ``precision`` is that of the sampled-action Q
    evaluations."""
    require_policy_head(
        cfg,
        PolicyHead.tanh_normal,
        "CQL needs the tanh_normal head (it samples policy actions in [-1, 1] with their density)",
    )
    nets = NetworkConfig.of_algo(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = FusedCQLLoss(
        actor,
        make_qvalue(obs_dim, act_dim, nets),
        loss_function=cfg.loss_function,
        alpha_init=cfg.alpha_init,
        fixed_alpha=cfg.fixed_alpha,
        action_spec=action_spec(act_dim),
        temperature=cfg.temperature,
        min_q_weight=cfg.min_q_weight,
        num_random=cfg.num_random,
        precision=cfg.precision,
        max_q_backup=cfg.max_q_backup,
        with_lagrange=cfg.with_lagrange,
        lagrange_thresh=cfg.lagrange_threshold,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    extra = {} if cfg.fixed_alpha else {"alpha": ([loss.log_alpha], cfg.lr_alpha)}
    if cfg.with_lagrange:
        extra["alpha_prime"] = ([loss.log_alpha_prime], cfg.lr_alpha_prime)
    optimizer = adam(loss, cfg, "actor", "qvalue", **extra)
    updater = SoftUpdate(loss, tau=cfg.tau)
    # loss_actor_bc is TorchRL's optional BC warm-start objective, not part of CQL's actor loss
    return Algorithm("cql", loss, optimizer, actor, (updater,), frozenset({"loss_actor_bc"}))


SPEC = register_algorithm(CQLConfig, build_cql, label="CQL", color="tab:orange")
