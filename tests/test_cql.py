"""FusedCQLLoss: CQL(H) against a hand computation, TorchRL's CQLLoss bug, bf16 vs fp32."""

from __future__ import annotations

import math

import pytest
import torch
from loss_batches import ACT, make_batch, make_nets
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.objectives import CQLLoss

from disa_iql.algorithms import ALGORITHMS, make_algorithm
from disa_iql.losses import FusedCQLLoss
from disa_iql.losses.cql import cql_logsumexp
from disa_iql.networks import action_spec

W, T = 0.5, 1.0  # conservative weight, temperature


def _build(cls=FusedCQLLoss, hidden=(32, 32), num_random=4, **kwargs):
    actor, q, _ = make_nets(hidden=hidden)
    torch.manual_seed(1)
    loss = cls(
        actor,
        q,
        loss_function="l2",
        action_spec=action_spec(ACT),
        min_q_weight=W,
        temperature=T,
        num_random=num_random,
        **kwargs,
    )
    loss.make_value_estimator(gamma=0.99)
    return loss


def _q(loss, params, state, action):
    """Q_i(s, a) by plain module calls, one member at a time: ``[E, ...]``."""
    values = []
    for member in params.unbind(0):
        td = TensorDict({"observation": state, "action": action}, state.shape[:-1])
        with member.to_module(loss.qvalue_network):
            values.append(loss.qvalue_network(td)["state_action_value"].squeeze(-1))
    return torch.stack(values)


def _recorded_q_calls(loss, batch) -> tuple[TensorDict, list[tuple]]:
    """The loss on ``batch`` and its Q calls in order, as ``(params, state, action)``."""
    calls, q_call = [], loss._q

    def spy(params, state, action, dtype=None):
        calls.append((params, state, action))
        return q_call(params, state, action, dtype)

    loss._q = spy
    return loss(batch.clone()), calls


def test_cql_logsumexp_is_over_all_actions_of_a_state():
    g = torch.Generator().manual_seed(0)
    q, log_mu = torch.randn(2, 3, 6, generator=g), torch.randn(3, 6, generator=g)
    q_data = torch.randn(2, 3, generator=g)
    expected = torch.empty(2, 3)
    for e in range(2):
        for b in range(3):
            total = sum(math.exp((q[e, b, j] - log_mu[b, j]) / T) for j in range(6))
            expected[e, b] = W * (T * math.log(total) - q_data[e, b])
    torch.testing.assert_close(cql_logsumexp(q, log_mu, q_data, T, W), expected)


def test_fused_cql_matches_hand_computation():
    """Record every Q call of the loss, recompute all terms with plain module calls."""
    loss, batch = _build(precision="fp32"), make_batch(batch=8)
    out, calls = _recorded_q_calls(loss, batch)
    (_, next_s, next_a), (_, s, a), (_, s_rep, a_sampled), _ = calls
    obs, next_obs = batch["observation"], batch["next", "observation"]
    n = loss.num_random
    assert torch.equal(next_s, next_obs) and torch.equal(s, obs)
    assert torch.equal(s_rep, obs.unsqueeze(1).expand(-1, 3 * n, -1))  # all actions at s
    assert a_sampled[:, :n].abs().max() <= 1 and a_sampled.shape == (8, 3 * n, ACT)

    with torch.no_grad():
        online, target = loss.qvalue_network_params, loss.target_qvalue_network_params
        q_data = _q(loss, online, obs, batch["action"])
        next_v = _q(loss, target, next_obs, next_a).min(0).values
        not_done = 1 - batch["next", "terminated"].float().squeeze(-1)
        y = batch["next", "reward"].squeeze(-1) + 0.99 * not_done * next_v
        actor = loss.actor_network
        log_mu = [torch.full((8, n), -ACT * math.log(2.0))]
        for state, part in ((obs, a_sampled[:, n : 2 * n]), (next_obs, a_sampled[:, 2 * n :])):
            with loss.actor_network_params.to_module(actor):
                dist = actor.get_dist(TensorDict({"observation": state}, [8]))
            log_mu.append(dist.log_prob(part.transpose(0, 1)).transpose(0, 1))
        q_sampled = _q(loss, online, s_rep, a_sampled)
        lse = torch.logsumexp(q_sampled - torch.cat(log_mu, 1), dim=-1)
        expected_cql = (W * (lse - q_data)).sum(0).mean()
    torch.testing.assert_close(out["loss_qvalue"], ((q_data - y) ** 2).sum(0).mean())
    torch.testing.assert_close(out["loss_cql"], expected_cql, rtol=1e-4, atol=1e-5)


def test_torchrl_cql_takes_logsumexp_per_sampled_action():
    """Upstream bug (TorchRL 0.14 CQLLoss.cql_loss): its log-sum-exp runs over the 3 action
    sources of each sampled action, not over the 3 N actions of a state, and pi(.|s') actions
    are scored at s'. Rebuild both from the Q values TorchRL computed."""
    loss, batch = _build(CQLLoss), make_batch(batch=8)
    rec, n = {}, loss.num_random
    q_call, policy_call = loss._vmap_qvalue_network00, loss._get_policy_actions

    def spy_q(td, params):
        out = q_call(td, params)
        rec["obs"], rec["q"] = td["observation"], out["state_action_value"].squeeze(-1)
        return out

    def spy_policy(data, params, num_actions):
        td, log_pi = policy_call(data, params, num_actions)
        rec.setdefault("log_pi", []).append(log_pi)
        return td, log_pi

    loss._vmap_qvalue_network00, loss._get_policy_actions = spy_q, spy_policy
    td = batch.clone()
    out = loss(td)
    q_random, q_curr, q_new = rec["q"].split(2)  # [2, B*N] each, rows b*N + j
    curr_log_pi, new_log_pi = rec["log_pi"][-2:]
    next_rep = batch["next", "observation"].repeat_interleave(n, 0)
    assert torch.equal(rec["obs"][4], next_rep)  # pi(.|s') actions evaluated at s'
    sources = torch.stack(
        [q_random + ACT * math.log(2.0), q_new - new_log_pi, q_curr - curr_log_pi], -1
    )
    q_data = torch.cat([td["pred_q1"], td["pred_q2"]], -1).T  # [2, B]
    per_action = T * torch.logsumexp(sources / T, -1)  # [2, B*N]: what TorchRL computes
    torchrl_formula = W * (per_action.mean(-1, keepdim=True) - q_data).sum(0).mean()
    torch.testing.assert_close(out["loss_cql"], torchrl_formula)
    per_state = sources.unflatten(1, (8, n)).flatten(-2)  # [2, B, 3N]: CQL(H)
    cql_h = cql_logsumexp(per_state, torch.zeros(8, 3 * n), q_data, T, W).sum(0).mean()
    assert (cql_h - torchrl_formula).abs() > 0.5  # about W E log N apart, not rounding


def test_bf16_agrees_with_fp32():
    """Same weights and samples: bf16 sampled-action Q changes loss_cql by < 1% and keeps
    the Q gradient direction (cosine > 0.99); the other terms are unchanged."""
    batch = make_batch(batch=32)
    results = {}
    for precision in ("fp32", "bf16"):
        loss = _build(hidden=(256, 256), num_random=50, precision=precision)
        torch.manual_seed(2)
        out = loss(batch.clone())
        loss.zero_grad()
        (out["loss_qvalue"] + out["loss_cql"]).backward()
        grad = torch.cat([p.grad.flatten() for p in loss.qvalue_network_params.values(True, True)])
        results[precision] = out, grad
    (fp32, g32), (bf16, g16) = results["fp32"], results["bf16"]
    torch.testing.assert_close(bf16["loss_cql"], fp32["loss_cql"], rtol=1e-2, atol=1e-2)
    for key in ("loss_qvalue", "loss_actor", "loss_actor_bc", "entropy"):
        assert torch.equal(bf16[key], fp32[key]), key
    assert torch.nn.functional.cosine_similarity(g16, g32, dim=0) > 0.99


def test_bf16_training_reduces_the_critic_loss():
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS["cql"].config))
    cfg.update(hidden_sizes=[32, 32], num_random=5, lr_qvalue=1e-3)
    torch.manual_seed(0)
    algo = make_algorithm(cfg, 11, ACT)
    assert algo.loss.precision == "bf16"  # the default
    batch = make_batch(batch=64)
    losses = [algo.update(batch.clone()) for _ in range(20)]
    first, last = losses[0], losses[-1]
    assert last["loss_qvalue"] + last["loss_cql"] < first["loss_qvalue"] + first["loss_cql"]


def test_precision_is_validated_and_configurable():
    with pytest.raises(ValueError, match="precision"):
        _build(precision="fp16")
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS["cql"].config))
    cfg.update(hidden_sizes=[32, 32], precision="fp32")
    assert make_algorithm(cfg, 11, ACT).loss.precision == "fp32"


def test_max_q_backup_is_the_max_over_sampled_actions_of_the_ensemble_min():
    """The authors' (d3rlpy's) max-Q backup, recomputed from the loss's own Q calls: the
    target is r + gamma (1 - d) max_j min_i Q'_i(s', a_j), no entropy term, and the N actions
    are pi(.|s') samples evaluated at s'."""
    loss, batch = _build(precision="fp32", max_q_backup=True), make_batch(batch=8)
    out, calls = _recorded_q_calls(loss, batch)
    params, next_s, next_a = calls[0]
    n, obs, next_obs = loss.num_random, batch["observation"], batch["next", "observation"]
    assert params is loss.target_qvalue_network_params
    assert next_a.shape == (n, 8, ACT) and torch.equal(next_s, next_obs.expand(n, -1, -1))
    with torch.no_grad():
        per_action = torch.stack([_q(loss, params, next_obs, next_a[j]) for j in range(n)])
        next_v = per_action.min(1).values.max(0).values  # [N, E, B] -> [B]
        not_done = 1 - batch["next", "terminated"].float().squeeze(-1)
        y = batch["next", "reward"].squeeze(-1) + 0.99 * not_done * next_v
        q_data = _q(loss, loss.qvalue_network_params, obs, batch["action"])
    torch.testing.assert_close(out["loss_qvalue"], ((q_data - y) ** 2).sum(0).mean())


def test_lagrange_scales_the_conservative_term_and_only_grows():
    """With the Lagrange form, loss_cql = alpha' sum_i w max(0, mean_B gap_i - tau) (the
    same samples as the plain loss: gap_i = cql_i / w), alpha' detached in it; the alpha'
    loss is its negative member mean, so with tau = 0 a step can only raise alpha'."""
    batch = make_batch(batch=16)
    plain, lagrange = _build(precision="fp32"), _build(precision="fp32", with_lagrange=True)
    with torch.no_grad():
        lagrange.log_alpha_prime.fill_(math.log(2.0))
    torch.manual_seed(3)
    out = lagrange(batch.clone())
    torch.manual_seed(3)
    plain_out = plain(td := batch.clone())
    member = torch.stack([td["cql_q1_loss"].mean(), td["cql_q2_loss"].mean()]).clamp_min(0)
    torch.testing.assert_close(out["loss_cql"], 2.0 * member.sum())
    torch.testing.assert_close(out["loss_alpha_prime"], -2.0 * member.mean())
    assert torch.equal(out["alpha_prime"], torch.tensor(2.0))
    for key in ("loss_qvalue", "loss_actor"):
        assert torch.equal(out[key], plain_out[key]), key
    out["loss_alpha_prime"].backward()
    assert lagrange.log_alpha_prime.grad < 0  # gradient descent raises alpha'
    high = _build(precision="fp32", with_lagrange=True, lagrange_thresh=1e6)
    assert high(batch.clone())["loss_cql"] == 0  # the gap below the threshold: no term


def test_authors_cql_protocol_builds_the_switches_into_the_loss():
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS["cql"].config))
    cfg.update(hidden_sizes=[32, 32], num_random=4, max_q_backup=True, with_lagrange=True)
    algo = make_algorithm(cfg, 11, ACT)
    assert algo.loss.max_q_backup and algo.loss.with_lagrange
    groups = {g["name"]: g["params"] for g in algo.optimizer.param_groups}
    assert groups["alpha_prime"] == [algo.loss.log_alpha_prime]
    before = float(algo.loss.log_alpha_prime)
    algo.update(make_batch(batch=32))
    assert float(algo.loss.log_alpha_prime) > before


def test_bf16_on_a_cpu_that_emulates_it_is_warned(capsys):
    from disa_iql.train import seed_run as app

    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS["cql"].config))
    cfg.update(hidden_sizes=[32, 32])
    algo = make_algorithm(cfg, 11, ACT)
    algo.emulate_bf16 = True
    app.warn_emulated_bf16(algo)
    assert "fp32 kernels" in (out := capsys.readouterr().out) and "algo.precision=fp32" in out
    algo.matmul_dtype = torch.bfloat16
    app.warn_emulated_bf16(algo)
    assert "set experiment.precision=fp32 algo.precision=fp32" in capsys.readouterr().out
    native = make_algorithm(cfg, 11, ACT)
    native.emulate_bf16 = False  # the native kernels: nothing to warn about
    app.warn_emulated_bf16(native)
    assert capsys.readouterr().out == ""
