"""Behaviour cloning (TorchRL ``BCLoss``, :class:`~disa_iql.losses.bc.AnnotatedBCLoss`)."""

from __future__ import annotations

from dataclasses import dataclass

from disa_iql.algorithms.base import AlgoConfig, Algorithm, PolicyHead, adam, register_algorithm
from disa_iql.losses.bc import AnnotatedBCLoss
from disa_iql.networks import PROBABILISTIC_HEADS, NetworkConfig, make_actor


@dataclass
class BCConfig(AlgoConfig):
    """MSE regression with the ``deterministic`` head (d3rlpy's and the authors' BC);
    negative log-likelihood of the dataset actions with a probabilistic head."""

    name: str = "bc"
    policy_head: PolicyHead = PolicyHead.deterministic


def build_bc(cfg: BCConfig, obs_dim: int, act_dim: int) -> Algorithm:
    """Behaviour cloning: MSE to the dataset actions with the ``deterministic`` head (TorchRL
    BCLoss ``loss_function="l2"``: mean over batch and action dimensions), negative
    log-likelihood with a probabilistic head."""
    nets = NetworkConfig.of_algo(cfg)
    actor = make_actor(obs_dim, act_dim, nets)
    loss = AnnotatedBCLoss(actor, loss_function=None if nets.head in PROBABILISTIC_HEADS else "l2")
    return Algorithm("bc", loss, adam(loss, cfg, "actor"), actor, stackable=True)


SPEC = register_algorithm(BCConfig, build_bc, label="BC", color="tab:blue")
