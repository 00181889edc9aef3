"""bf16 GEMMs on the fp32 kernels (disa_iql/precision.py) against PyTorch's own bf16 GEMMs."""

from __future__ import annotations

import pytest
import torch
from loss_batches import make_batch
from omegaconf import OmegaConf
from train_helpers import compose_train

from disa_iql.algorithms import ALGORITHMS, make_algorithm
from disa_iql.algorithms import base as algorithms_base
from disa_iql.algorithms.stacked import StackedAlgorithm
from disa_iql.precision import EmulatedBF16Gemms, bf16_gemms
from disa_iql.train.app import run

BF16 = torch.bfloat16
ULP = 2.0**-7  # one bf16 rounding step, relative (8 significand bits)


def _operands(*shapes: tuple[int, ...]) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return [torch.randn(*shape, generator=g).to(BF16) for shape in shapes]


GEMMS = {
    "mm": (torch.mm, ((64, 300), (300, 200))),
    "addmm": (torch.addmm, ((200,), (64, 300), (300, 200))),
    "bmm": (torch.bmm, ((3, 64, 300), (3, 300, 200))),
    "baddbmm": (torch.baddbmm, ((3, 64, 200), (3, 64, 300), (3, 300, 200))),
}


@pytest.mark.parametrize("name", list(GEMMS))
def test_emulated_gemms_round_as_the_native_bf16_kernel_does(name):
    """bf16 in, bf16 out, each element the native result or one rounding step from it plus
    fp32 accumulation error (only the summation order may differ: k 2^-24 sum |a b| for an
    inner dimension k), nearly all of them equal, and rounded as far from the exact product
    as bf16 rounds, not as close as an fp32 result would be."""
    op, shapes = GEMMS[name]
    args = _operands(*shapes)
    native = op(*args)
    with EmulatedBF16Gemms() as mode:
        emulated = op(*args)
    assert mode.count == 1 and emulated.dtype == BF16 == native.dtype
    exact = op(*(a.double() for a in args))
    inner = shapes[-1][-2]
    abs_products = op(*(a.double().abs() for a in args))
    err = (emulated.double() - native.double()).abs()
    assert bool((err <= ULP * native.double().abs() + inner * 2.0**-24 * abs_products).all())
    assert (err == 0).double().mean() > 0.99
    unrounded = op(*(a.float() for a in args)).double()
    assert (emulated.double() - exact).abs().mean() > 10 * (unrounded - exact).abs().mean()


def test_other_ops_and_fp32_gemms_pass_through_untouched():
    x, w = torch.randn(8, 5), torch.randn(5, 4)
    with EmulatedBF16Gemms() as mode:
        y = x @ w
        z = torch.relu(x.to(BF16))
    assert mode.count == 0
    assert torch.equal(y, x @ w) and torch.equal(z, torch.relu(x.to(BF16)))
    with bf16_gemms(False) as nothing:
        assert nothing is None


def test_the_backward_gemms_of_autocast_are_emulated_too():
    """A Linear under bf16 autocast: 1 forward and 2 backward GEMMs, gradients as native."""
    torch.manual_seed(0)
    layer, x = torch.nn.Linear(40, 30), torch.randn(16, 40, requires_grad=True)
    grads = {}
    for emulate in (False, True):
        layer.zero_grad()
        x.grad = None
        with bf16_gemms(emulate) as mode, torch.autocast("cpu", dtype=BF16):
            layer(x).float().square().sum().backward()
        grads[emulate] = (x.grad.clone(), layer.weight.grad.clone())
        if emulate:
            assert mode.count == 3
    for native, emulated in zip(grads[False], grads[True], strict=True):
        torch.testing.assert_close(emulated, native, rtol=2 * ULP, atol=1e-3)


def _cfg(name: str) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[name].config))
    cfg.update(hidden_sizes=[32, 32], **({"num_random": 4} if name == "cql" else {}))
    return cfg


@pytest.mark.parametrize("name", ["bc", "cql", "iql", "disa_iql"])
def test_an_update_with_emulated_gemms_follows_the_native_bf16_update(name):
    """Three steps on the same batches: emulated and native bf16 agree far more closely than
    either agrees with fp32 (the emulation is bf16 arithmetic, not fp32 in disguise)."""
    runs = {}
    for label, dtype, emulate in (
        ("fp32", None, None),
        ("native", BF16, False),
        ("emulated", BF16, True),
    ):
        torch.manual_seed(0)
        algo = make_algorithm(_cfg(name), 7, 3)
        algo.emulate_bf16 = emulate
        if name == "cql":
            algo.loss.precision = "fp32" if dtype is None else "bf16"
        else:
            algo.matmul_dtype = dtype
        assert algo.emulating_bf16 is (emulate is True)
        for step in range(3):
            torch.manual_seed(step)
            out = algo.update(make_batch(batch=64, seed=step, obs=7, act=3))
        runs[label] = torch.cat([p.detach().flatten() for p in algo.loss.parameters()])
        assert out.get(next(k for k in out.keys() if k.startswith("loss_"))).isfinite()  # noqa: SIM118
    to_native = (runs["emulated"] - runs["native"]).abs().max()
    fp32_to_native = (runs["fp32"] - runs["native"]).abs().max()
    assert to_native < fp32_to_native / 4, (float(to_native), float(fp32_to_native))


def test_emulation_is_chosen_on_a_cpu_without_bf16_units(monkeypatch):
    monkeypatch.setattr(algorithms_base, "emulates_bf16", lambda device: True)
    fp32, bf16, native = (make_algorithm(_cfg("iql"), 7, 3) for _ in range(3))
    bf16.matmul_dtype = native.matmul_dtype = BF16
    native.emulate_bf16 = False
    assert (fp32.emulating_bf16, bf16.emulating_bf16, native.emulating_bf16) == (False, True, False)
    monkeypatch.setattr(algorithms_base, "emulates_bf16", lambda device: False)
    bf16_on_amx = make_algorithm(_cfg("iql"), 7, 3)
    bf16_on_amx.matmul_dtype = BF16
    assert not bf16_on_amx.emulating_bf16


def test_a_stacked_bf16_update_is_emulated_under_vmap():
    members = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        members.append(make_algorithm(_cfg("iql"), 7, 3))
        members[-1].matmul_dtype, members[-1].emulate_bf16 = BF16, True
    stacked = StackedAlgorithm.of(members)
    assert stacked.emulating_bf16
    batch = torch.stack([make_batch(batch=16, seed=k, obs=7, act=3) for k in (0, 1)])
    out = stacked.update(batch)
    assert out["loss_qvalue"].shape == (2,) and out["loss_qvalue"].isfinite().all()


@pytest.mark.slow  # a whole run; the choice of the emulation is checked in-process above
def test_a_bf16_run_records_how_its_gemms_ran(tiny_dataset, tmp_path):
    results = run(
        compose_train(tiny_dataset, "experiment.precision=bf16", algo="bc"), tmp_path / "bf16"
    )
    expected = "fp32 kernels" if algorithms_base.emulates_bf16("cpu") else "native"
    assert results["bf16_gemms"] == expected
    assert "bf16_gemms" not in run(compose_train(tiny_dataset, algo="bc"), tmp_path / "fp32")
