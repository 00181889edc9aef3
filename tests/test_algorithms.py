"""Algorithm registry: every name builds a working loss, optimiser, updater and policy."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from loss_batches import make_batch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.objectives import BCLoss, CQLLoss, IQLLoss, TD3BCLoss

from disa_iql.algorithms import ALGORITHMS, algo_config, make_algorithm
from disa_iql.algorithms.disa_iql import DiSAIQLConfig
from disa_iql.algorithms.iql import QEstimate
from disa_iql.errors import ConfigError
from disa_iql.losses import DiSAIQLLoss
from disa_iql.penalties import TVPenaltyConfig
from disa_iql.policy import UnitActionPolicy


def _cfg(name: str, **overrides):
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[name].config))
    cfg.update(hidden_sizes=[32, 32], **overrides)
    return cfg


@pytest.mark.parametrize(
    ("name", "loss_type"),
    [
        ("bc", BCLoss),
        ("cql", CQLLoss),
        ("iql", IQLLoss),
        ("disa_iql", DiSAIQLLoss),
        ("disa_ensemble", DiSAIQLLoss),
        ("td3_bc", TD3BCLoss),
    ],
)
def test_every_algorithm_takes_a_gradient_step(name, loss_type):
    overrides = {"num_random": 4} if name == "cql" else {}
    if name == "disa_iql":
        overrides = {"penalty": {"name": "kl", "alpha_0": 0.5}}
    if name == "disa_ensemble":
        name, overrides = "disa_iql", {"penalty": {"name": "ensemble", "num_critics": 5}}
    algo = make_algorithm(_cfg(name, **overrides), 7, 3)
    assert isinstance(algo.loss, loss_type)
    batch = make_batch(batch=16, obs=7, act=3)  # two_bias mode: obs 7-D, action 3-D
    before = [p.detach().clone() for p in algo.loss.parameters()]
    out = algo.update(batch)
    assert all(torch.isfinite(v).all() for v in out.values())
    assert any(not torch.equal(b, p) for b, p in zip(before, algo.loss.parameters(), strict=True))
    kinds = [type(s).__name__ for s in algo.schedules]
    own = {"bc": [], "disa_iql": ["SoftUpdate", "AlphaSchedule"], "td3_bc": ["DelayedTargetUpdate"]}
    expected = own.get(name, ["SoftUpdate"])
    assert kinds == expected


@pytest.mark.parametrize("name", list(ALGORITHMS))
def test_building_an_algorithm_warns_nothing(name, recwarn):
    """TorchRL's ``convert_to_functional`` warns when a loss class lacks an annotation of a
    parameter set it registers (BCLoss: ``target_actor_network_params``); ours declare them."""
    make_algorithm(_cfg(name, **({"num_random": 4} if name == "cql" else {})), 7, 3)
    assert [str(w.message)[:80] for w in recwarn] == []


def test_disa_uses_penalty_config_and_total_steps():
    algo = make_algorithm(_cfg("disa_iql", total_steps=123, penalty={"name": "tv", "c": 2.0}), 7, 3)
    assert algo.loss.total_steps == 123 and algo.loss.penalty.config.c == 2.0
    assert algo.loss.penalty.alpha_0 == 1.0  # TVPenaltyConfig's default


def test_a_builder_receives_its_config_dataclass_with_enums_and_the_penalty_dataclass(
    monkeypatch,
):
    """The recorded ``config.json`` form (Enum names as strings, the penalty a dict of only
    some fields) becomes the algorithm's dataclass once: what every builder is given."""
    raw = _cfg("disa_iql", q_estimate="mean_online", penalty={"name": "tv", "c": 2.0})
    cfg = algo_config(raw)
    assert type(cfg) is DiSAIQLConfig and cfg.q_estimate is QEstimate.mean_online
    assert cfg.penalty == TVPenaltyConfig(c=2.0) and cfg.hidden_sizes == [32, 32]
    assert algo_config(cfg) is cfg  # an instance is taken as it is
    seen, spec = [], ALGORITHMS["disa_iql"]

    def build(config, obs_dim, act_dim):
        seen.append(config)
        return spec.build(config, obs_dim, act_dim)

    monkeypatch.setitem(ALGORITHMS, "disa_iql", dataclasses.replace(spec, build=build))
    make_algorithm(raw, 7, 3)
    assert seen == [cfg]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"expectile": "high"}, "algo.expectile: Value 'high' of type 'str' could not be"),
        ({"expectiles": 0.7}, "algo.expectiles: Key 'expectiles' not in 'DiSAIQLConfig'"),
        ({"update_order": "random"}, "algo.update_order: Invalid value 'random'"),
        ({"penalty": {"name": "tv", "radius": 1.0}}, "algo.penalty.radius: Key 'radius' not in"),
        ({"penalty": {"name": "tv", "c": "big"}}, "algo.penalty.c: Value 'big'"),
        ({"penalty": {"name": "tvv"}}, "unknown penalty 'tvv'; valid penalties: chi2, count"),
        ({"penalty": "???"}, "algo.penalty is not set"),
    ],
)
def test_an_unknown_key_or_a_wrong_type_is_one_line_naming_the_key(overrides, message):
    with pytest.raises(ConfigError) as error:
        make_algorithm(_cfg("disa_iql", **overrides), 7, 3)
    assert str(error.value).startswith(message) and "\n" not in str(error.value)


def test_evaluation_policy_is_deterministic_and_in_bounds():
    algo = make_algorithm(_cfg("iql"), 7, 3)
    td = TensorDict({"observation": torch.randn(64, 7)}, [64])
    policy = UnitActionPolicy(algo.actor, -torch.ones(3), torch.ones(3), deterministic=True)
    a1, a2 = policy(td.clone())["action"], policy(td.clone())["action"]
    assert torch.equal(a1, a2) and a1.abs().max() <= 1
    assert not a1.requires_grad


def test_optimiser_groups_carry_config_learning_rates():
    algo = make_algorithm(_cfg("iql", lr_actor=1e-3, lr_value=2e-3), 7, 3)
    lrs = {g["name"]: g["lr"] for g in algo.optimizer.param_groups}
    assert lrs == {"actor": 1e-3, "qvalue": 1e-4, "value": 2e-3}


def test_unknown_algorithm_lists_valid_names():
    with pytest.raises(ConfigError, match="bc, cql, disa_iql, iql"):
        make_algorithm({"name": "td3"}, 7, 3)
    assert list(ALGORITHMS)[:4] == ["bc", "cql", "iql", "disa_iql"]  # the paper's order


def test_cql_update_optimises_cql_terms_but_not_the_bc_warm_start_term():
    """CQL's gradient step is d/dtheta of actor + qvalue + cql + alpha losses, without BC."""
    algo = make_algorithm(_cfg("cql", num_random=4), 7, 3)
    batch = make_batch(batch=16, obs=7, act=3)
    params = list(algo.loss.parameters())
    torch.manual_seed(0)
    out = algo.loss(batch.clone())
    assert "loss_actor_bc" in out
    expected_total = sum(
        v for k, v in out.items() if k.startswith("loss_") and k != "loss_actor_bc"
    )
    expected = torch.autograd.grad(expected_total, params, allow_unused=True)
    algo.optimizer.step = lambda: None  # keep the weights: compare the gradients only
    algo.schedules = ()
    torch.manual_seed(0)
    algo.update(batch.clone())
    for p, g in zip(params, expected, strict=True):
        if g is None:
            assert p.grad is None or not p.grad.abs().any()
        else:
            torch.testing.assert_close(p.grad, g)


@pytest.mark.parametrize("name", ["bc", "cql", "iql", "disa_iql", "td3_bc"])
def test_bf16_matmuls_keep_float32_parameters_gradients_and_losses(name):
    """``matmul_dtype=bf16``: the same losses to bf16 rounding, every loss term, gradient and
    parameter float32 (only the matmuls inside the networks run in bf16)."""
    overrides = {"num_random": 4} if name == "cql" else {}
    batch = make_batch(batch=64, obs=7, act=3)
    losses = {}
    for dtype in (None, torch.bfloat16):
        torch.manual_seed(0)
        algo = make_algorithm(_cfg(name, **overrides), 7, 3)
        algo.matmul_dtype = dtype
        algo.optimizer.step = lambda: None  # keep the weights: compare one step's numbers
        torch.manual_seed(1)
        losses[dtype] = algo.update(batch.clone())
        grads = [p.grad for p in algo.loss.parameters() if p.grad is not None]
        assert grads and all(g.dtype == torch.float32 for g in grads)
        assert all(p.dtype == torch.float32 for p in algo.loss.parameters())
    for key, value in losses[None].items():
        if key.startswith("loss_"):
            low = losses[torch.bfloat16][key]
            assert low.dtype == torch.float32, key
            torch.testing.assert_close(low, value, rtol=0.05, atol=0.02, msg=key)
    terms = [k for k in losses[None].keys() if k.startswith("loss_")]  # noqa: SIM118 (a TensorDict iterates its batch)
    assert any(not torch.equal(losses[None][k], losses[torch.bfloat16][k]) for k in terms)
