"""TD3+BC (Fujimoto and Gu, 2021): TorchRL's ``TD3BCLoss`` with TD3's delayed actor update."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import SoftUpdate

from disa_iql.algorithms.base import (
    Algorithm,
    CriticConfig,
    PolicyHead,
    adam,
    register_algorithm,
    require_policy_head,
)
from disa_iql.losses import FusedTD3BCLoss
from disa_iql.networks import NetworkConfig, action_spec, make_actor, make_qvalue
from disa_iql.validation import AT_LEAST_ONE, NON_NEGATIVE, Bound


@dataclass
class TD3BCConfig(CriticConfig):
    """The paper's defaults (its Table: Adam 3e-4 for both networks, gamma 0.99, tau 0.005,
    two critics, MSE; ``alpha`` 2.5, target noise 0.2 clipped at 0.5, policy delay 2, in
    units of the [-1, 1] action box). The deterministic head is TD3's actor. The paper's
    standardised observations are ``preprocess.observation=standardize``, set for
    ``algo=td3_bc`` by ``conf/protocol_algo/<protocol>_td3_bc.yaml``."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "alpha": NON_NEGATIVE,
        "policy_noise": NON_NEGATIVE,
        "noise_clip": NON_NEGATIVE,
        "policy_delay": AT_LEAST_ONE,
    }

    name: str = "td3_bc"
    policy_head: PolicyHead = PolicyHead.deterministic
    lr_actor: float = 3e-4
    lr_qvalue: float = 3e-4
    alpha: float = 2.5  # lambda = alpha / mean|Q|: the weight of Q against the BC term
    policy_noise: float = 0.2  # std of the target policy's Gaussian noise (action units)
    noise_clip: float = 0.5  # that noise clipped to [-noise_clip, noise_clip]
    policy_delay: int = 2  # critic updates per actor and target-network update


class DelayedTargetUpdate:
    """The schedule of :class:`TD3BCAlgorithm`: after an update that stepped the actor, the
    Polyak update of the target networks; after every update, the loss's ``update_step``
    counter (its checkpointed phase of the delay) moves on by one."""

    def __init__(self, loss: FusedTD3BCLoss, tau: float) -> None:
        self.loss = loss
        self.updater = SoftUpdate(loss, tau=tau)

    def step(self) -> None:
        if self.loss.actor_step_due:
            self.updater.step()
        self.loss.update_step += 1


@dataclass
class TD3BCAlgorithm(Algorithm):
    """TD3's update order: each step a critic step; every ``policy_delay``-th step then an
    actor step on the updated critic (TorchRL's TD3+BC recipe and the paper's code), and the
    target update (:class:`DelayedTargetUpdate`). Returns ``loss_qvalue`` every step and
    ``loss_actor``, ``bc_loss``, ``lmbd`` at actor steps."""

    def _update(self, batch: TensorDictBase) -> TensorDictBase:
        loss: FusedTD3BCLoss = self.loss  # type: ignore[assignment]
        with self._autocast():
            loss_qvalue, _ = loss.qvalue_loss(batch)
        self._step(loss_qvalue)
        terms = {"loss_qvalue": loss_qvalue}
        if loss.actor_step_due:
            with self._autocast():
                loss_actor, metadata = loss.actor_loss(batch)
            self._step(loss_actor)
            terms["loss_actor"] = loss_actor
            terms |= {key: metadata[key] for key in ("bc_loss", "lmbd")}
        return TensorDict(terms)


def build_td3_bc(cfg: TD3BCConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """TD3+BC on fresh deterministic-actor and Q networks: one Adam group per network, the
    delayed target update; not stackable (the target-policy noise is drawn in the loss)."""
    require_policy_head(
        cfg,
        PolicyHead.deterministic,
        "TD3+BC's actor is deterministic (its loss differentiates Q through pi(s))",
    )
    nets = NetworkConfig.of_algo(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = FusedTD3BCLoss(
        actor,
        make_qvalue(obs_dim, act_dim, nets),
        action_spec=action_spec(act_dim),
        num_qvalue_nets=cfg.num_qvalue_nets,
        alpha=cfg.alpha,
        policy_noise=cfg.policy_noise,
        noise_clip=cfg.noise_clip,
        loss_function=cfg.loss_function,
        policy_delay=cfg.policy_delay,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    optimizer = adam(loss, cfg, "actor", "qvalue")
    schedule = DelayedTargetUpdate(loss, tau=cfg.tau)
    return TD3BCAlgorithm("td3_bc", loss, optimizer, actor, (schedule,))


SPEC = register_algorithm(TD3BCConfig, build_td3_bc, label="TD3+BC", color="tab:purple")
