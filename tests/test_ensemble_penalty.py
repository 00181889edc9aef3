"""penalty=ensemble: beta times the sample std over K critics at the batch's pairs."""

from __future__ import annotations

import statistics

import pytest
import torch
from loss_batches import build, make_batch, make_nets
from omegaconf import OmegaConf
from test_td3_bc import assert_resumes_bit_identically
from torch import nn
from train_helpers import compose_train

from disa_iql.algorithms import ALGORITHMS, make_algorithm
from disa_iql.errors import ConfigError
from disa_iql.losses import DiSAIQLLoss
from disa_iql.penalties import EnsemblePenalty, PenaltyInputs, make_penalty
from disa_iql.train.config import validate

OBS, ACT = 7, 3


def _cfg(**overrides) -> dict:
    cfg = OmegaConf.to_container(
        OmegaConf.structured(ALGORITHMS["disa_iql"].config), enum_to_str=True
    )
    penalty = {"name": "ensemble", "num_critics": 5, "alpha_0": 0.5}
    return {**cfg, "hidden_sizes": [32, 32], "penalty": penalty, **overrides}


def test_penalty_is_the_sample_std_of_the_critics_by_hand():
    """Linear critics Q_k(x) = w_k . x + b_k set by hand; the std over k is the sample std
    (K - 1 in the variance), not the population one."""
    weights = [(1.0, -1.0), (2.0, 0.5), (-1.0, 0.0), (0.5, 3.0), (0.0, -2.0)]
    biases = [0.0, 1.0, -0.5, 2.0, 0.25]
    pairs = [(1.0, 2.0), (0.0, 1.0), (3.0, -1.0)]  # cat([s, a]) of three samples
    penalty = EnsemblePenalty(num_critics=5)
    penalty.build_networks(lambda: nn.Linear(2, 1))
    with torch.no_grad():
        penalty.critic_params["weight"].copy_(torch.tensor(weights).unsqueeze(1))
        penalty.critic_params["bias"].copy_(torch.tensor(biases).unsqueeze(1))
    members = list(zip(weights, biases, strict=True))
    q = [[w0 * x0 + w1 * x1 + b for (w0, w1), b in members] for x0, x1 in pairs]  # [B][K]
    inputs = PenaltyInputs(None, torch.zeros(3), qvalue_input=torch.tensor(pairs))
    inputs.td_target = torch.tensor([1.0, 0.0, -2.0])  # the critics' TD target y
    shape, terms = penalty.terms(inputs)
    torch.testing.assert_close(shape, torch.tensor([statistics.stdev(row) for row in q]))
    assert not torch.allclose(shape, torch.tensor([statistics.pstdev(row) for row in q]))
    squares = [sum((v - y) ** 2 for v in row) for row, y in zip(q, (1.0, 0.0, -2.0), strict=True)]
    torch.testing.assert_close(terms["loss_ensemble"], torch.tensor(squares))


def _members_q(penalty: EnsemblePenalty, x: torch.Tensor) -> torch.Tensor:
    """Q_k(x) member by member (a Python loop over the K critics: the reference)."""
    template = penalty.__dict__["_template"]
    params = penalty.critic_params.flatten_keys(".")
    calls = [
        torch.func.functional_call(template, dict(params[k].items()), (x,)).squeeze(-1)
        for k in range(params.shape[0])
    ]
    return torch.stack(calls)


def test_disa_penalty_and_critic_loss_at_the_batch_pairs_by_hand():
    """In DiSA-IQL: P = alpha_0 std_k Q_k(s, a) at t = 0, at the batch's (s, a) (the count
    penalty's pairs), and each critic regressed on IQL's unpenalised r + gamma (1 - d) V(s')."""
    nets, batch = make_nets(OBS, ACT), make_batch(batch=16, obs=OBS, act=ACT)
    penalty = make_penalty("ensemble", alpha_0=0.3, num_critics=6)
    loss = build(DiSAIQLLoss, nets, penalty=penalty, total_steps=10, reduction="none")
    out = loss(batch.clone())
    x = torch.cat([batch["observation"], batch["action"]], -1)
    q = _members_q(loss.penalty, x)
    assert q.shape == (6, 16)
    torch.testing.assert_close(out["penalty"], 0.3 * q.detach().std(0))
    with torch.no_grad(), loss.value_network_params.to_module(loss.value_network):
        next_v = loss.value_network(batch["next"].clone())["state_value"]
    done = batch["next", "terminated"].float()
    target = (batch["next", "reward"] + 0.99 * (1 - done) * next_v).squeeze(-1)
    torch.testing.assert_close(out["loss_ensemble"], (q - target).pow(2).sum(0))
    torch.testing.assert_close(out["ensemble_std"], q.detach().std(0))


def test_fewer_than_five_critics_are_refused_naming_the_bound(tmp_path):
    message = r"penalty.num_critics=4 is out of range: it must be >= 5 \(default 10\)"
    with pytest.raises(ConfigError, match=message):
        make_penalty("ensemble", num_critics=4)
    cfg = compose_train(tmp_path, "penalty=ensemble", "algo.penalty.num_critics=4")
    with pytest.raises(ConfigError, match=f"^algo.{message}; fix the override"):
        validate(cfg, tmp_path)  # before any work: the dataset is not even looked for
    assert make_penalty("ensemble", num_critics=5).config.num_critics == 5


def test_critics_are_independent_and_evaluated_in_one_vmapped_call():
    torch.manual_seed(0)
    algo = make_algorithm(_cfg(penalty={"name": "ensemble", "num_critics": 7}), OBS, ACT)
    penalty = algo.loss.penalty
    first = penalty.critic_params["0", "weight"]
    assert first.shape == (7, 32, OBS + ACT)  # one stacked [K, ...] storage
    for i in range(7):
        for j in range(i):
            assert not torch.equal(first[i], first[j]), (i, j)
        for iql in algo.loss.qvalue_network_params["module", "0", "weight"]:
            assert not torch.equal(first[i], iql)
    calls = []
    penalty.__dict__["_template"].register_forward_pre_hook(lambda *_: calls.append(1))
    x = torch.randn(16, OBS + ACT)
    q = penalty.critics(x)
    assert len(calls) == 1 and q.shape == (7, 16)  # one traced call for the K members
    torch.testing.assert_close(q, _members_q(penalty, x))  # to float rounding (bmm vs mm)


def test_the_critics_are_trained_by_their_own_term_in_their_own_adam_group():
    torch.manual_seed(0)
    algo = make_algorithm(_cfg(lr_qvalue=2e-4), OBS, ACT)
    loss = algo.loss
    own = [p for _, p in loss.penalty.named_parameters()]
    groups = {g["name"]: g for g in algo.optimizer.param_groups}
    assert list(groups) == ["actor", "qvalue", "value", "penalty"]
    assert groups["penalty"]["lr"] == 2e-4 and groups["penalty"]["params"] == own
    out = loss(make_batch(batch=16, obs=OBS, act=ACT))
    others = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
    assert all(g is None for g in torch.autograd.grad(others, own, allow_unused=True))
    grads = torch.autograd.grad(out["loss_ensemble"], list(loss.parameters()), allow_unused=True)
    reached = {id(p) for p, g in zip(loss.parameters(), grads, strict=True) if g is not None}
    assert reached == {id(p) for p in own}
    before = [p.detach().clone() for p in own]
    algo.update(make_batch(batch=16, obs=OBS, act=ACT))
    assert all(not torch.equal(b, p) for b, p in zip(before, own, strict=True))
    sequential = make_algorithm(_cfg(update_order="sequential"), OBS, ACT)
    order = ("loss_ensemble", "loss_qvalue", "loss_value", "loss_actor")
    assert sequential.sequential_terms == order


def test_the_critics_are_checkpointed_and_resume_bit_identically(tmp_path):
    algo = assert_resumes_bit_identically(_cfg(), tmp_path)
    assert any(key.startswith("penalty.critic_params.") for key in algo.loss.state_dict())
