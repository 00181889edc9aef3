"""TD3+BC: the fused loss against TorchRL's TD3BCLoss, the policy delay, the defaults."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import torch
from loss_batches import make_batch, make_nets
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.objectives import SoftUpdate, TD3BCLoss

from disa_iql.algorithms import ALGORITHMS, Algorithm, make_algorithm
from disa_iql.algorithms.td3_bc import TD3BCAlgorithm
from disa_iql.errors import ConfigError
from disa_iql.losses import FusedTD3BCLoss
from disa_iql.networks import action_spec
from disa_iql.policy import UnitActionPolicy
from disa_iql.train.checkpoint import (
    LATEST,
    RunMeta,
    build_algorithm,
    load_checkpoint,
    restore,
    save_checkpoint,
)

OBS, ACT = 7, 3
TERMS = ("loss_actor", "loss_qvalue", "bc_loss", "lmbd", "target_value", "pred_value")


def _cfg(**overrides) -> dict:
    cfg = OmegaConf.to_container(
        OmegaConf.structured(ALGORITHMS["td3_bc"].config), enum_to_str=True
    )
    return {**cfg, "hidden_sizes": [32, 32], **overrides}


def _loss(loss_cls, nets, **kwargs):
    """``loss_cls`` on copies of ``nets`` (the critics' extra member drawn from one seed)."""
    actor, qvalue = (copy.deepcopy(n) for n in nets)
    torch.manual_seed(1)  # TorchRL re-initialises the extra ensemble members from the RNG
    loss = loss_cls(actor, qvalue, action_spec=action_spec(ACT), loss_function="l2", **kwargs)
    loss.make_value_estimator(gamma=0.99)
    SoftUpdate(loss, tau=0.005)  # targets with an updater: TorchRL warns of none otherwise
    return loss


def _terms_and_grads(loss, batch, seed: int):
    """TorchRL's forward (actor then Q term) with the target noise drawn after
    ``manual_seed(seed)``, and the gradients of the two losses' sum."""
    torch.manual_seed(seed)
    out = loss(batch.clone())
    loss.zero_grad()
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    return out, {k: p.grad.clone() for k, p in loss.named_parameters() if p.grad is not None}


def test_fused_td3_bc_equals_torchrl_td3bc():
    """Same parameters and the same target noise: the same loss values and gradients, bitwise
    (as FusedIQLLoss against IQLLoss)."""
    actor, qvalue, _ = make_nets(OBS, ACT, head="deterministic")
    kwargs = {"alpha": 2.5, "policy_noise": 0.2, "noise_clip": 0.5, "num_qvalue_nets": 2}
    ref = _loss(TD3BCLoss, (actor, qvalue), **kwargs)
    fused = _loss(FusedTD3BCLoss, (actor, qvalue), **kwargs)
    for key, value in ref.state_dict().items():
        assert torch.equal(value, fused.state_dict()[key]), key
    # the target actor's noisy action hits the box: the clamp is part of what is compared
    batch = make_batch(batch=64, obs=OBS, act=ACT)
    (out_ref, grads_ref), (out_fused, grads_fused) = (
        _terms_and_grads(loss, batch, seed=3) for loss in (ref, fused)
    )
    for key in TERMS:
        torch.testing.assert_close(out_fused[key], out_ref[key], rtol=0, atol=0, msg=key)
    assert grads_ref.keys() == grads_fused.keys() and len(grads_ref) == 12  # actor 6, Q 6
    for key, grad in grads_ref.items():
        torch.testing.assert_close(grads_fused[key], grad, rtol=0, atol=0, msg=key)
    other_noise, _ = _terms_and_grads(fused, batch, seed=4)
    assert not torch.equal(other_noise["target_value"], out_fused["target_value"])


def test_actor_loss_is_lambda_q_plus_bc_by_hand():
    actor, qvalue, _ = make_nets(OBS, ACT, head="deterministic")
    loss = _loss(FusedTD3BCLoss, (actor, qvalue), alpha=2.5)
    batch = make_batch(batch=16, obs=OBS, act=ACT)
    value, meta = loss.actor_loss(batch)
    with torch.no_grad():
        with loss.actor_network_params.to_module(loss.actor_network):
            pi = loss.actor_network(batch.clone())["action"]
        with loss.qvalue_network_params[0].to_module(loss.qvalue_network):
            td = TensorDict({"observation": batch["observation"], "action": pi}, [16])
            q1 = loss.qvalue_network(td)["state_action_value"].squeeze(-1)
    lmbd = 2.5 / q1.abs().mean()
    hand = -lmbd * q1.mean() + (pi - batch["action"]).pow(2).mean()
    torch.testing.assert_close(value, hand)
    torch.testing.assert_close(meta["lmbd"], lmbd)


def _leaves(td) -> list[torch.Tensor]:
    return [t.detach().clone() for t in td.values(True, True)]


def _changed(before: list[torch.Tensor], td) -> bool:
    return any(not torch.equal(b, a) for b, a in zip(before, td.values(True, True), strict=True))


@pytest.mark.parametrize("delay", [2, 3])
def test_policy_delay_steps_the_actor_and_the_targets_every_delay_th_update(delay):
    """The critic moves every step; actor and both target networks only at updates
    delay, 2 delay, ... (the paper's ``total_it % policy_freq == 0``)."""
    torch.manual_seed(0)
    algo = make_algorithm(_cfg(policy_delay=delay), OBS, ACT)
    assert isinstance(algo, TD3BCAlgorithm) and not algo.stackable
    loss = algo.loss
    nets = {
        "actor": loss.actor_network_params,
        "qvalue": loss.qvalue_network_params,
        "target_actor": loss.target_actor_network_params,
        "target_qvalue": loss.target_qvalue_network_params,
    }
    for step in range(1, 2 * delay + 2):
        before = {name: _leaves(td) for name, td in nets.items()}
        out = algo.update(make_batch(batch=16, seed=step, obs=OBS, act=ACT))
        actor_step = step % delay == 0
        moved = {name: _changed(before[name], td) for name, td in nets.items()}
        delayed = dict.fromkeys(("actor", "target_actor", "target_qvalue"), actor_step)
        assert moved == {**delayed, "qvalue": True}, step
        assert ("loss_actor" in out) is actor_step and "loss_qvalue" in out
        assert int(loss.update_step) == step


def test_actor_step_follows_the_critic_step_on_the_updated_critic():
    """TD3's order within a step: the actor's loss is evaluated after the critic's update."""
    torch.manual_seed(0)
    algo = make_algorithm(_cfg(policy_delay=1), OBS, ACT)
    batch = make_batch(batch=16, obs=OBS, act=ACT)
    before = copy.deepcopy(algo.loss)
    out = algo.update(batch.clone())
    before.qvalue_network_params.data.copy_(algo.loss.qvalue_network_params.data)
    expected, _ = before.actor_loss(batch.clone())  # old actor, updated critic
    torch.testing.assert_close(out["loss_actor"], expected.detach(), rtol=0, atol=0)


def test_paper_defaults_and_deterministic_evaluation():
    cfg = ALGORITHMS["td3_bc"].config()
    assert (cfg.alpha, cfg.policy_noise, cfg.noise_clip, cfg.policy_delay) == (2.5, 0.2, 0.5, 2)
    assert (cfg.lr_actor, cfg.lr_qvalue, cfg.gamma, cfg.tau) == (3e-4, 3e-4, 0.99, 0.005)
    assert cfg.policy_head.name == "deterministic" and cfg.loss_function == "l2"
    assert ALGORITHMS["td3_bc"].label == "TD3+BC"
    algo = make_algorithm(_cfg(), OBS, ACT)
    assert {g["name"]: g["lr"] for g in algo.optimizer.param_groups} == {
        "actor": 3e-4,
        "qvalue": 3e-4,
    }
    policy = UnitActionPolicy(algo.actor, -torch.ones(ACT), torch.ones(ACT), deterministic=True)
    td = TensorDict({"observation": torch.randn(32, OBS)}, [32])
    first, second = policy(td.clone())["action"], policy(td.clone())["action"]
    assert torch.equal(first, second) and first.abs().max() <= 1


def test_a_probabilistic_head_is_refused_with_the_fix():
    with pytest.raises(ConfigError, match="set algo.policy_head=deterministic"):
        make_algorithm(_cfg(policy_head="tanh_normal"), OBS, ACT)


def assert_resumes_bit_identically(cfg: dict, tmp_path: Path, steps: int = 3) -> Algorithm:
    """``2 steps`` updates straight against ``steps``, a checkpoint through the training app's
    own save / load / restore (the global RNG moved on in between, as in a new process),
    ``steps`` more: bitwise the same weights, optimiser state and global RNG; returns the
    resumed algorithm."""
    meta = RunMeta({"algo": cfg}, OBS, ACT, [-1.0] * ACT, [1.0] * ACT)
    cpu = torch.device("cpu")
    batches = [make_batch(batch=16, seed=s, obs=OBS, act=ACT) for s in range(2 * steps)]
    torch.manual_seed(0)
    straight = build_algorithm(meta, cpu)
    for batch in batches:
        straight.update(batch.clone())
    rng = torch.get_rng_state()
    torch.manual_seed(0)
    first, sampler = build_algorithm(meta, cpu), torch.Generator().manual_seed(0)
    for batch in batches[:steps]:
        first.update(batch.clone())
    path = save_checkpoint(tmp_path / LATEST, first, meta, steps, [], sampler)
    torch.rand(100)
    resumed = build_algorithm(meta, cpu)
    restore(resumed, load_checkpoint(path), sampler, path)
    for batch in batches[steps:]:
        resumed.update(batch.clone())
    assert torch.equal(torch.get_rng_state(), rng)
    expected, got = straight.loss.state_dict(), resumed.loss.state_dict()
    assert expected.keys() == got.keys()
    for key, value in expected.items():
        assert torch.equal(value, got[key]), key
    expected, got = straight.optimizer.state_dict(), resumed.optimizer.state_dict()
    assert expected["param_groups"] == got["param_groups"]
    for index, state in expected["state"].items():
        for name, value in state.items():
            assert torch.equal(value, got["state"][index][name]), (index, name)
    return resumed


def test_a_checkpoint_resumes_the_delay_phase_noise_and_targets_bit_identically(tmp_path):
    """3 + 3 updates (a checkpoint after the 3rd: between two actor steps of delay 2)."""
    resumed = assert_resumes_bit_identically(_cfg(), tmp_path)
    assert int(resumed.loss.update_step) == 6
