"""DiSAIQLLoss and FusedIQLLoss against TorchRL's IQLLoss and hand computations."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
import torch
from loss_batches import build, losses_and_grads, make_batch, make_nets
from torchrl.objectives import IQLLoss, SoftUpdate

from disa_iql.losses import AlphaSchedule, DiSAIQLLoss, FusedIQLLoss
from disa_iql.penalties import (
    CountPenalty,
    CountPenaltyConfig,
    Penalty,
    PenaltyInputs,
    register_penalty,
)

TERMS = ("loss_actor", "loss_qvalue", "loss_value", "entropy")


def _assert_same(a, b, exact: bool = True):
    """Same loss terms and gradients: bitwise, or to float32 rounding if not ``exact``."""
    (out_a, grads_a), (out_b, grads_b) = a, b
    tol = {"rtol": 0, "atol": 0} if exact else {"rtol": 1e-5, "atol": 1e-7}
    for key in TERMS:
        torch.testing.assert_close(out_a[key], out_b[key], **tol, msg=key)
    assert grads_a.keys() == grads_b.keys() and grads_a
    for key in grads_a:
        torch.testing.assert_close(grads_a[key], grads_b[key], **tol, msg=key)


@pytest.mark.parametrize("num_q", [1, 2, 3])
def test_fused_iql_equals_torchrl_iql(num_q):
    """Bitwise, including a single Q net (read as an ensemble of one)."""
    nets, batch = make_nets(), make_batch()
    ref = losses_and_grads(build(IQLLoss, nets, num_qvalue_nets=num_q), batch)
    fused = losses_and_grads(build(FusedIQLLoss, nets, num_qvalue_nets=num_q), batch)
    _assert_same(ref, fused)


@pytest.mark.parametrize("how", ["none", "alpha0"])
def test_disa_without_penalty_is_exactly_iql(how):
    nets, batch = make_nets(), make_batch()
    penalty = "none" if how == "none" else CountPenalty(alpha_0=0.0)
    disa = build(DiSAIQLLoss, nets, penalty=penalty, total_steps=10)
    disa_out = losses_and_grads(disa, batch)
    _assert_same(losses_and_grads(build(IQLLoss, nets), batch), disa_out)  # TorchRL's IQL
    _assert_same(losses_and_grads(build(FusedIQLLoss, nets), batch), disa_out)  # ours


def _ensemble_q(loss, batch):
    """Q_i(s, a) for every ensemble member, by plain module calls: ``[E, B]``."""
    values = []
    for params in loss.qvalue_network_params.unbind(0):
        with params.to_module(loss.qvalue_network):
            values.append(loss.qvalue_network(batch.clone())["state_action_value"].squeeze(-1))
    return torch.stack(values)


def test_disa_q_target_and_advantage_match_hand_computation():
    nets, batch = make_nets(), make_batch(batch=16)
    gamma, alpha0, steps = 0.9, 0.3, 4
    disa = build(
        DiSAIQLLoss,
        nets,
        gamma=gamma,
        penalty=CountPenalty(alpha_0=alpha0),
        total_steps=steps,
        reduction="none",
    )
    disa.schedule_step.fill_(1)  # alpha_t = 0.3 * (1 - 1/4)
    out = disa(batch.clone())

    with torch.no_grad():
        actor, _, value_net = nets
        next_v = value_net(batch["next"].clone())["state_value"].squeeze(-1)
        v = value_net(batch.clone())["state_value"].squeeze(-1)
        n = batch["visit_count"].squeeze(-1)
        p = alpha0 * (1 - 1 / steps) * torch.log(n) / n
        r = batch["next", "reward"].squeeze(-1)
        not_term = 1 - batch["next", "terminated"].squeeze(-1).float()
        target = r + gamma * not_term * (next_v - p)
        q = _ensemble_q(disa, batch)
        expected_q_loss = ((q - target) ** 2).sum(0)
        min_q = q.min(0).values  # target nets == online nets at construction
        log_prob = actor.get_dist(batch.clone()).log_prob(batch["action"])
        expected_actor = -(torch.exp(3.0 * (min_q - v - p)).clamp_max(100) * log_prob)

    torch.testing.assert_close(out["penalty"], p)
    torch.testing.assert_close(out["loss_qvalue"], expected_q_loss)
    torch.testing.assert_close(out["loss_actor"], expected_actor)
    torch.testing.assert_close(out["loss_value"], IQLLoss.loss_value_diff(min_q - v, 0.7))


class _Spy(Penalty):
    """Wraps a penalty and records what it returned."""

    def __init__(self, inner: Penalty) -> None:
        super().__init__(inner.config)
        self.inner = inner
        self.requires_value_grad = inner.requires_value_grad
        self.outputs: list[torch.Tensor] = []

    def forward(self, inputs: PenaltyInputs) -> torch.Tensor:
        out = self.inner(inputs)
        self.outputs.append(out)
        return out


class _Constant(Penalty):
    requires_count = False

    def __init__(self, values: torch.Tensor, alpha_0: float) -> None:
        super().__init__(alpha_0=alpha_0)
        self.values = values

    def forward(self, inputs: PenaltyInputs) -> torch.Tensor:
        return self.values


@pytest.mark.parametrize("kind", ["count", "tv", "kl", "chi2", "wasserstein"])
def test_penalty_reaches_no_network_gradient(kind):
    from disa_iql.penalties import make_penalty

    nets, batch = make_nets(), make_batch()
    spy = _Spy(make_penalty(kind, alpha_0=0.5))
    out, grads = losses_and_grads(build(DiSAIQLLoss, nets, penalty=spy, total_steps=10), batch)
    (p,) = spy.outputs
    assert out["penalty"].abs() > 0 and not p.requires_grad
    # Same weights, the same numbers injected as a constant: identical losses and gradients.
    constant = build(DiSAIQLLoss, nets, penalty=_Constant(p.detach().clone(), 0.5), total_steps=10)
    c_out, c_grads = losses_and_grads(constant, batch)
    for key in TERMS:
        torch.testing.assert_close(out[key], c_out[key], rtol=0, atol=0)
    for key in grads:
        torch.testing.assert_close(grads[key], c_grads[key], rtol=0, atol=0)


def test_alpha_schedule_is_linear_stepped_explicitly_and_resumes_from_state_dict():
    nets, batch = make_nets(), make_batch()
    loss = build(DiSAIQLLoss, nets, penalty=CountPenalty(alpha_0=0.2), total_steps=4)
    schedule, seen = AlphaSchedule(loss), []
    for _ in range(6):
        seen.append(loss(batch.clone())["alpha"].item())
        schedule.step()
    assert seen == pytest.approx([0.2, 0.15, 0.1, 0.05, 0.0, 0.0])
    loss(batch.clone())  # computing the loss never moves the schedule
    assert int(loss.schedule_step) == 6

    state = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)
    state.schedule_step.fill_(3)
    resumed = build(DiSAIQLLoss, nets, penalty=CountPenalty(alpha_0=0.1), total_steps=10)
    resumed.load_state_dict(state.state_dict())
    assert "schedule_step" in state.state_dict()
    assert resumed.alpha == pytest.approx(0.1 * (1 - 3 / 10))


def test_public_term_methods_apply_the_penalty():
    """DiSA's actor_loss / qvalue_loss / value_loss equal its forward's terms (penalised),
    not IQLLoss's plain IQL ones."""
    nets, batch = make_nets(), make_batch()
    loss = build(DiSAIQLLoss, nets, penalty=CountPenalty(alpha_0=5.0), total_steps=10)
    out = loss(batch.clone())
    plain = build(FusedIQLLoss, nets)(batch.clone())
    for key, method in (
        ("loss_actor", loss.actor_loss),
        ("loss_qvalue", loss.qvalue_loss),
        ("loss_value", loss.value_loss),
    ):
        value, _ = method(batch.clone())
        assert torch.equal(value, out[key]), key
    assert not torch.equal(out["loss_actor"], plain["loss_actor"])
    assert not torch.equal(out["loss_qvalue"], plain["loss_qvalue"])
    assert torch.equal(out["loss_value"], plain["loss_value"])  # the penalty is not in V's loss


def test_set_keys_renames_count_and_reward():
    nets, batch = make_nets(), make_batch()
    ref = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)(batch.clone())
    renamed = batch.clone()
    renamed.rename_key_("visit_count", "n_sa")
    renamed.rename_key_(("next", "reward"), ("next", "r"))
    loss = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)
    loss.set_keys(visit_count="n_sa", reward="r")
    assert "n_sa" in loss.in_keys
    out = loss(renamed)
    for key in TERMS:
        assert torch.equal(out[key], ref[key])


def test_soft_update_moves_target_q_only():
    nets, batch = make_nets(), make_batch()
    loss = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)
    updater = SoftUpdate(loss, tau=0.5)
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(1.0)
    before = loss.target_qvalue_network_params.clone()
    updater.step()
    after = loss.target_qvalue_network_params
    for key, value in before.items(True, True):
        online = loss.qvalue_network_params.get(key)
        torch.testing.assert_close(after.get(key), 0.5 * value + 0.5 * online)
    out = loss(batch.clone())
    assert math.isfinite(out["loss_qvalue"].item())


@pytest.mark.parametrize(
    "key", ["observation", "action", "visit_count", ("next", "reward"), ("next", "observation")]
)
def test_nan_in_batch_names_the_key(key):
    nets, batch = make_nets(), make_batch()
    batch.get(key)[3, 0] = float("nan")
    loss = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)
    with pytest.raises(ValueError, match="NaN or inf") as err:
        loss(batch)
    assert repr(key) in str(err.value)


def test_missing_count_key_is_reported():
    nets, batch = make_nets(), make_batch()
    del batch["visit_count"]
    with pytest.raises(KeyError, match="visit_count"):
        build(DiSAIQLLoss, nets, penalty="count", total_steps=10)(batch)
    out = build(DiSAIQLLoss, nets, penalty="none", total_steps=10)(batch)
    assert out["penalty"] == 0


@dataclass
class _HalfCountConfig(CountPenaltyConfig):
    name: str = "test_half_count"


@register_penalty
class _HalfCount(CountPenalty):
    """A user-registered penalty: half the paper's count penalty."""

    Config = _HalfCountConfig

    def forward(self, inputs: PenaltyInputs) -> torch.Tensor:
        return 0.5 * super().forward(inputs)


def test_user_penalty_selected_by_name():
    nets, batch = make_nets(), make_batch()
    user = build(DiSAIQLLoss, nets, penalty="test_half_count", total_steps=10)(batch.clone())
    paper = build(DiSAIQLLoss, nets, penalty="count", total_steps=10)(batch.clone())
    torch.testing.assert_close(user["penalty"], 0.5 * paper["penalty"])
