"""Each penalty against its docs/design.md section 6.2 formula on hand-made batches."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from disa_iql.errors import ConfigError
from disa_iql.penalties import (
    Chi2Penalty,
    CountPenalty,
    KLPenalty,
    NoPenalty,
    PenaltyInputs,
    TVPenalty,
    WassersteinPenalty,
    available_penalties,
    make_penalty,
)

COUNTS = torch.tensor([0.0, 1.0, 4.0, 16.0, 100.0])  # 0 is clamped to 1
NEXT_V = torch.tensor([1.0, 3.0, -1.0, 2.0, 0.0])  # min -1, population std sqrt(2)


def _inputs(grad=None) -> PenaltyInputs:
    return PenaltyInputs(count=COUNTS, next_value=NEXT_V, next_value_grad=grad)


def test_registry_lists_builtin_kinds():
    assert {"none", "count", "tv", "kl", "chi2", "wasserstein"} <= set(available_penalties())


def test_unknown_penalty_lists_valid_names():
    with pytest.raises(ConfigError) as err:
        make_penalty("entropy")
    message = str(err.value)
    assert "'entropy'" in message
    for name in ("none", "count", "tv", "kl", "chi2", "wasserstein"):
        assert name in message


def test_none_is_zero():
    assert torch.equal(NoPenalty()(_inputs()), torch.zeros(5))


def test_count_paper_formula():
    expected = torch.tensor([0.0, 0.0, math.log(4) / 4, math.log(16) / 16, math.log(100) / 100])
    torch.testing.assert_close(CountPenalty()(_inputs()), expected)


def test_count_log1p_formula_and_clip():
    expected = torch.tensor([math.log(2), math.log(2), math.log(5) / 4, math.log(17) / 16, 0.0])
    expected[-1] = math.log(101) / 100
    torch.testing.assert_close(CountPenalty(log1p=True)(_inputs()), expected)
    clipped = CountPenalty(log1p=True, num_states=1.5)(_inputs())  # ln 1.5 < ln 2
    assert clipped.max().item() == pytest.approx(math.log(1.5))


def test_count_decreases_for_n_at_least_3_and_log1p_is_monotone():
    n = torch.arange(1, 2001, dtype=torch.float32)
    paper = CountPenalty()(PenaltyInputs(count=n, next_value=torch.zeros_like(n)))
    assert torch.all(paper[3:] < paper[2:-1])  # N >= 3 (index 2 is N = 3)
    assert paper[0] == 0 and paper[1] > paper[0]  # rises until N = e
    log1p = CountPenalty(log1p=True)(PenaltyInputs(count=n, next_value=torch.zeros_like(n)))
    assert torch.all(log1p[1:] < log1p[:-1])


def test_tv_formula():
    rho = torch.clamp(0.5 / COUNTS.clamp_min(1).sqrt(), max=1.0)
    torch.testing.assert_close(TVPenalty(c=0.5)(_inputs()), rho * (NEXT_V + 1.0))
    big = TVPenalty(c=10.0)(_inputs())  # rho saturates at 1 -> V(s') - min V(s')
    torch.testing.assert_close(big[:2], (NEXT_V + 1.0)[:2])


def test_kl_formula():
    rho = torch.clamp(0.3 / COUNTS.clamp_min(1), max=0.2)
    expected = torch.sqrt(2 * rho) * math.sqrt(2.0)
    torch.testing.assert_close(KLPenalty(c=0.3, rho_max=0.2)(_inputs()), expected)


def test_chi2_formula():
    rho = torch.clamp(0.3 / COUNTS.clamp_min(1), max=0.2)
    expected = torch.sqrt(rho) * math.sqrt(2.0)
    torch.testing.assert_close(Chi2Penalty(c=0.3, rho_max=0.2)(_inputs()), expected)


def test_wasserstein_formula():
    grad = torch.zeros(5, 3)
    grad[:, 0], grad[:, 1] = 3.0, 4.0  # norm 5
    expected = 0.2 / COUNTS.clamp_min(1).sqrt() * 5.0
    torch.testing.assert_close(WassersteinPenalty(c=0.2)(_inputs(grad)), expected)


def test_wasserstein_in_loss_uses_grad_of_value_at_next_state():
    """With a linear V(s) = w.s the loss feeds ||w|| to the penalty."""
    from loss_batches import build, make_batch, make_nets

    from disa_iql.losses import DiSAIQLLoss

    actor, q, _ = make_nets()
    linear = nn.Linear(11, 1)
    value = TensorDictModule(linear, in_keys=["observation"], out_keys=["state_value"])
    batch = make_batch(batch=8)
    penalty = WassersteinPenalty(alpha_0=1.0, c=1.0)
    loss = build(DiSAIQLLoss, (actor, q, value), penalty=penalty, total_steps=10)
    loss.reduction = "none"
    out = loss(batch.clone())
    n = batch["visit_count"].squeeze(-1).clamp_min(1)
    expected = linear.weight.detach().norm() / n.sqrt()
    torch.testing.assert_close(out["penalty"], expected)


def test_negative_alpha_rejected():
    with pytest.raises(ValueError, match="alpha_0"):
        CountPenalty(alpha_0=-1.0)
