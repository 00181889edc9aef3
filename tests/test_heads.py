"""Policy heads: actions, scores against TorchRL's distributions and hand computations, and
the losses built on them (IQL, DiSA-IQL without penalty, BC's MSE, CQL's requirement)."""

from __future__ import annotations

import math

import pytest
import torch
from loss_batches import build, losses_and_grads, make_batch, make_nets
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import IQLLoss

from disa_iql.algorithms import ALGORITHMS, make_algorithm
from disa_iql.losses import DiSAIQLLoss, FusedIQLLoss
from disa_iql.losses.actor_score import actor_score
from disa_iql.networks import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    POLICY_HEADS,
    NetworkConfig,
    TanhMeanStateFreeScale,
    head_of,
    make_actor,
)

OBS, ACT = 11, 5


def _obs(batch: int = 16) -> TensorDict:
    return TensorDict({"observation": torch.randn(batch, OBS)}, [batch])


def _mlp_out(actor, obs: torch.Tensor) -> torch.Tensor:
    """The raw MLP output mu of an actor (its first module)."""
    mlp = next(m for m in actor.modules() if m.__class__.__name__ == "MLP")
    return mlp(obs)


@pytest.mark.parametrize("head", POLICY_HEADS)
def test_each_head_acts_deterministically_in_the_unit_box(head):
    torch.manual_seed(0)
    actor = make_actor(OBS, ACT, NetworkConfig(hidden_sizes=(16,), head=head))
    assert head_of(actor) == head
    td = _obs()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1, a2 = actor(td.clone())["action"], actor(td.clone())["action"]
    assert a1.shape == (16, ACT) and torch.equal(a1, a2) and a1.abs().max() < 1
    if head != "tanh_normal":  # the evaluation action is tanh(mu), the Normal's mean
        torch.testing.assert_close(a1, torch.tanh(_mlp_out(actor, td["observation"])))


def test_unknown_head_names_the_valid_ones():
    with pytest.raises(ValueError, match="gaussian_tanh_mean"):
        make_actor(OBS, ACT, NetworkConfig(head="gaussian"))


def test_state_independent_log_std_is_squashed_into_its_range():
    scale = TanhMeanStateFreeScale(3)
    assert torch.allclose(scale.log_std(), torch.full((3,), -1.5))  # d3rlpy's start
    big = torch.tensor([-100.0, 0.0, 100.0])
    assert torch.allclose(scale.log_std(big), torch.tensor([LOG_STD_MIN, -1.5, LOG_STD_MAX]))
    _, sigma = scale(torch.randn(4, 3))
    assert sigma.shape == (4, 3) and torch.allclose(sigma, torch.full((4, 3), math.exp(-1.5)))


@pytest.mark.parametrize("head", POLICY_HEADS)
def test_actor_score_matches_the_distribution_or_the_squared_error(head):
    torch.manual_seed(1)
    actor = make_actor(OBS, ACT, NetworkConfig(hidden_sizes=(16, 16), head=head))
    td = _obs(32)
    action = torch.rand(32, ACT) * 2 - 1
    params = TensorDict.from_module(actor)
    score = actor_score(actor)(params, td["observation"], action)
    if head == "deterministic":
        expected = -(torch.tanh(_mlp_out(actor, td["observation"])) - action).pow(2).mean(-1)
    else:
        expected = actor.get_dist(td.clone()).log_prob(action)
    assert score.shape == (32,)
    torch.testing.assert_close(score, expected, rtol=1e-5, atol=1e-5)


def test_gaussian_score_by_hand():
    """log N(a; tanh(mu), sigma) summed over dimensions, sigma = exp(-1.5) at initialisation."""
    actor = make_actor(OBS, 2, NetworkConfig(hidden_sizes=(8,), head="gaussian_tanh_mean"))
    obs, action = torch.randn(3, OBS), torch.tensor([[1.0, -1.0], [0.0, 0.5], [0.9, 0.2]])
    mu = torch.tanh(_mlp_out(actor, obs))
    sigma = math.exp(-1.5)
    hand = -((action - mu) ** 2) / (2 * sigma**2) - math.log(sigma * math.sqrt(2 * math.pi))
    score = actor_score(actor)(TensorDict.from_module(actor), obs, action)
    torch.testing.assert_close(score, hand.sum(-1))


def test_fused_iql_with_gaussian_head_equals_torchrl_iql():
    """TorchRL's IQLLoss evaluates the IndependentNormal itself; ours from the parameters."""
    nets, batch = make_nets(head="gaussian_tanh_mean"), make_batch()
    ref_out, ref_grads = losses_and_grads(build(IQLLoss, nets), batch)
    out, grads = losses_and_grads(build(FusedIQLLoss, nets), batch)
    for key in ("loss_actor", "loss_qvalue", "loss_value", "entropy"):
        torch.testing.assert_close(out[key], ref_out[key], rtol=1e-5, atol=1e-6, msg=key)
    assert grads.keys() == ref_grads.keys()
    for key in grads:
        torch.testing.assert_close(grads[key], ref_grads[key], rtol=1e-4, atol=1e-6, msg=key)


@pytest.mark.parametrize("head", POLICY_HEADS)
def test_disa_without_penalty_gives_exactly_iql_for_every_head(head):
    nets, batch = make_nets(head=head), make_batch()
    iql_out, iql_grads = losses_and_grads(build(FusedIQLLoss, nets), batch)
    disa = build(DiSAIQLLoss, nets, penalty="none", total_steps=10)
    disa_out, disa_grads = losses_and_grads(disa, batch)
    for key in ("loss_actor", "loss_qvalue", "loss_value"):
        assert torch.equal(iql_out[key], disa_out[key]), key
    assert ("entropy" in list(iql_out.keys())) == (head != "deterministic")
    assert iql_grads.keys() == disa_grads.keys() and iql_grads
    assert all(torch.equal(iql_grads[k], disa_grads[k]) for k in iql_grads)


def test_deterministic_iql_actor_loss_is_advantage_weighted_mse():
    nets, batch = make_nets(head="deterministic"), make_batch(batch=8)
    loss = build(FusedIQLLoss, nets, num_qvalue_nets=2)
    out = loss(batch.clone())
    with torch.no_grad():
        obs, act = batch["observation"], batch["action"]
        q = []
        for params in loss.target_qvalue_network_params.unbind(0):
            with params.to_module(loss.qvalue_network):
                q.append(loss.qvalue_network(batch.clone())["state_action_value"].squeeze(-1))
        with loss.value_network_params.to_module(loss.value_network):
            v = loss.value_network(batch.clone())["state_value"].squeeze(-1)
        weight = torch.exp(3.0 * (torch.stack(q).min(0)[0] - v)).clamp_max(100)
        with loss.actor_network_params.to_module(loss.actor_network):
            pred = loss.actor_network(batch.clone())["action"]
        hand = (weight * (pred - act).pow(2).mean(-1)).mean()
    torch.testing.assert_close(out["loss_actor"], hand, rtol=1e-5, atol=1e-6)
    assert obs.shape == (8, OBS)


def _cfg(name: str, **overrides) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[name].config))
    return {**cfg, "hidden_sizes": [16, 16], **overrides}


def test_bc_deterministic_is_mse_and_probabilistic_is_nll():
    batch = make_batch(batch=16)
    algo = make_algorithm(_cfg("bc"), OBS, ACT)
    assert head_of(algo.actor) == "deterministic"
    out = algo.loss(batch.clone())
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        pred = algo.actor(batch.clone())["action"]
    torch.testing.assert_close(out["loss_bc"], (pred - batch["action"]).pow(2).mean())
    nll = make_algorithm(_cfg("bc", policy_head="gaussian_tanh_mean"), OBS, ACT)
    dist = nll.actor.get_dist(batch.clone())
    expected = -dist.log_prob(batch["action"]).mean()
    torch.testing.assert_close(nll.loss(batch.clone())["loss_bc"], expected)


def test_default_heads_per_algorithm():
    heads = {name: spec.config().policy_head.name for name, spec in ALGORITHMS.items()}
    iql_family = dict.fromkeys(("iql", "disa_iql"), "gaussian_tanh_mean")
    deterministic = dict.fromkeys(("bc", "td3_bc"), "deterministic")
    assert heads == {**deterministic, "cql": "tanh_normal", **iql_family}


def test_cql_refuses_a_head_without_bounded_density():
    with pytest.raises(ValueError, match="policy_head=tanh_normal"):
        make_algorithm(_cfg("cql", policy_head="gaussian_tanh_mean", num_random=2), OBS, ACT)
