"""Gradient steps per second of every offline algorithm vs a plain-PyTorch IQL.

Batch 256, 2 x 256 MLPs, CPU, ``--threads`` threads (2 by default). One step = loss forward,
backward, optimiser step and target update, as in training. Every entry is timed ``--repeats``
times, round-robin over all entries (so a change of machine load hits all of them), and its best
round is reported. Prints a markdown table and the load average before and after, then
``experiment.precision=bf16`` (every network matmul in bf16, ``Algorithm.matmul_dtype``)
against fp32 for BC, CQL, IQL and DiSA-IQL (count), measured in the same rounds; on a CPU
without bf16 units, whose bf16 GEMMs run on the fp32 kernels (:mod:`disa_iql.precision`),
also PyTorch's own bf16 GEMM (not for CQL: too slow).

    .venv/bin/python benchmarks/bench_losses.py [--steps 200] [--warmup 20] [--cql-steps 10]
        [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plain_iql import PlainIQL  # noqa: E402

from disa_iql.algorithms import ALGORITHMS, Algorithm, make_algorithm  # noqa: E402
from disa_iql.losses import FusedIQLLoss  # noqa: E402
from disa_iql.penalties import PENALTY_REGISTRY  # noqa: E402
from disa_iql.precision import emulates_bf16  # noqa: E402

OBS, ACT, BATCH = 11, 5, 256


def _batch() -> TensorDict:
    done = torch.rand(BATCH, 1) < 0.05
    return TensorDict(
        {
            "observation": torch.randn(BATCH, OBS),
            "action": torch.rand(BATCH, ACT) * 2 - 1,
            "visit_count": torch.randint(1, 100, (BATCH, 1)).float(),
            "next": {
                "observation": torch.randn(BATCH, OBS),
                "reward": torch.randn(BATCH, 1),
                "done": done,
                "terminated": done.clone(),
            },
        },
        [BATCH],
    )


def _rate(step: Callable[[], object], steps: int) -> float:
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - start)


def _load() -> str:
    return " / ".join(f"{x:.2f}" for x in os.getloadavg())


def _algorithm(
    name: str, penalty: str | None = None, matmul_dtype: torch.dtype | None = None, **overrides
) -> Algorithm:
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[name].config))
    cfg.update(overrides)
    if penalty is not None:
        cfg["penalty"] = OmegaConf.to_container(
            OmegaConf.structured(PENALTY_REGISTRY[penalty].Config)
        )
    algo = make_algorithm(cfg, OBS, ACT)
    algo.matmul_dtype = matmul_dtype
    return algo


def _update(algo: Algorithm, batch: TensorDict) -> Callable[[], object]:
    """One training step on a fresh copy of ``batch`` (the loss writes into its input)."""
    return lambda: algo.update(batch.clone())


def _torchrl_iql() -> Algorithm:
    """Our IQL algorithm with the stock torchrl IQLLoss forward (for reference)."""
    algo = _algorithm("iql")
    algo.loss.forward = super(FusedIQLLoss, algo.loss).forward
    return algo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200, help="timed steps per algorithm")
    parser.add_argument("--warmup", type=int, default=20, help="untimed steps first")
    parser.add_argument("--cql-steps", type=int, default=10, help="timed steps for CQL")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3, help="rounds; the best is reported")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    warnings.filterwarnings("ignore")
    load_before = _load()
    batch = _batch()

    plain = PlainIQL(OBS, ACT)
    tensors = (
        batch["observation"],
        batch["action"],
        batch["next", "reward"],
        batch["next", "observation"],
        batch["next", "terminated"],
    )
    entries: list[tuple[str, Callable[[], object], int]] = [
        ("plain PyTorch IQL (baseline)", lambda: plain.update(*tensors), args.steps),
        ("BC (BCLoss)", _update(_algorithm("bc"), batch), args.steps),
    ]
    for precision in ("bf16", "fp32"):
        algo = _algorithm("cql", precision=precision)
        label = f"CQL (FusedCQLLoss, 3 x 50 actions, {precision})"
        entries.append((label, _update(algo, batch), args.cql_steps))
    entries.append(
        ("IQL, stock torchrl IQLLoss.forward", _update(_torchrl_iql(), batch), args.steps)
    )
    entries.append(("IQL (FusedIQLLoss)", _update(_algorithm("iql"), batch), args.steps))
    for penalty in PENALTY_REGISTRY:
        algo = _algorithm("disa_iql", penalty=penalty)
        entries.append((f"DiSA-IQL, penalty={penalty}", _update(algo, batch), args.steps))
    #: experiment.precision=bf16 twins of (label of the fp32 entry, algo, penalty, overrides)
    twins = [
        ("BC (BCLoss)", "bc", None, {}),
        ("CQL (FusedCQLLoss, 3 x 50 actions, bf16)", "cql", None, {"precision": "bf16"}),
        ("IQL (FusedIQLLoss)", "iql", None, {}),
        ("DiSA-IQL, penalty=count", "disa_iql", "count", {}),
    ]
    #: on a CPU without bf16 units, bf16 GEMMs run on the fp32 kernels (disa_iql.precision);
    #: PyTorch's own bf16 GEMM, about 10x slower there, is timed beside them (CQL left out)
    fallback = emulates_bf16("cpu")
    for label, name, penalty, overrides in twins:
        algo = _algorithm(name, penalty, torch.bfloat16, **overrides)
        steps = args.cql_steps if name == "cql" else args.steps
        entries.append((f"{label}, all matmuls bf16", _update(algo, batch), steps))
        if fallback and name != "cql":
            slow = _algorithm(name, penalty, torch.bfloat16, **overrides)
            slow.emulate_bf16 = False
            entries.append(
                (f"{label}, bf16 on PyTorch's GEMM", _update(slow, batch), max(2, steps // 10))
            )

    best: dict[str, float] = {}
    for _ in range(args.repeats):
        for label, step, steps in entries:
            if label not in best:  # warm-up before the first round only
                _rate(step, min(args.warmup, max(2, steps // 5)))
            best[label] = max(best.get(label, 0.0), _rate(step, steps))

    base = best["plain PyTorch IQL (baseline)"]
    ours = best["IQL (FusedIQLLoss)"]
    print(f"\nGradient steps/s, batch {BATCH}, 2 x 256 MLPs, {args.threads} CPU threads,")
    print(f"best of {args.repeats} round-robin rounds; load average {load_before} -> {_load()}\n")
    print("| algorithm | steps/s | vs plain IQL | vs our IQL |")
    print("|---|---:|---:|---:|")
    for label, rate in best.items():
        print(f"| {label} | {rate:.1f} | {rate / base:.2f} | {rate / ours:.2f} |")
    gemm = "on the fp32 kernels" if fallback else "native"
    print(f"\nexperiment.precision=bf16 (all network matmuls; bf16 GEMMs {gemm}) against fp32,")
    print(
        "same rounds"
        + (" (and PyTorch's bf16 GEMM on this CPU without bf16 units):\n" if fallback else ":\n")
    )
    print(
        "| algorithm | fp32 steps/s | bf16 steps/s | bf16 / fp32 |"
        + (" PyTorch bf16 GEMM steps/s | its / fp32 |" if fallback else "")
    )
    print("|---|---:|---:|---:|" + ("---:|---:|" if fallback else ""))
    for label, *_ in twins:
        fp32, bf16 = best[label], best[f"{label}, all matmuls bf16"]
        row = f"| {label} | {fp32:.1f} | {bf16:.1f} | {bf16 / fp32:.2f} |"
        if fallback:
            slow = best.get(f"{label}, bf16 on PyTorch's GEMM")
            row += f" {slow:.1f} | {slow / fp32:.2f} |" if slow else " - | - |"
        print(row)


if __name__ == "__main__":
    main()
