"""Seed-stacked training (``seeds=[...]``) against one seed per run, on the real update.

For BC, IQL and DiSA-IQL (count) at the default sizes (2 x 256 networks, batch 256, the
``paper`` action mode's 11-D observations and 5-D actions): S single-seed algorithms each
stepped on its own batch (what S sequential runs, or S one-thread jobs, do per step) against
one :class:`~disa_iql.algorithms.stacked.StackedAlgorithm` of the same S seeds on the
stacked batches. Each in fp32 and with bf16 matmuls (``experiment.precision=bf16``), on one
thread, round-robin over the entries in each round (best of ``--repeats``). Reports
aggregate seed-steps/s and the ratio to the fp32 single-seed rate measured in the same
process. CQL is left out: it samples inside its loss and cannot be stacked.

    .venv/bin/python benchmarks/bench_stacked_training.py [--seeds 5] [--steps 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_losses import ACT, OBS, _batch  # noqa: E402

from disa_iql.algorithms import ALGORITHMS, Algorithm, make_algorithm  # noqa: E402
from disa_iql.algorithms.stacked import StackedAlgorithm  # noqa: E402
from disa_iql.precision import emulates_bf16  # noqa: E402
from disa_iql.runinfo import machine  # noqa: E402

CONFIGS = {
    "BC": ("bc", {}),
    "IQL": ("iql", {}),
    "DiSA-IQL (count)": ("disa_iql", {"penalty": {"name": "count", "alpha_0": 0.1}}),
}


def members(algo_cfg: dict, seeds: int, dtype: torch.dtype | None = None) -> list[Algorithm]:
    """``seeds`` algorithms of ``algo_cfg``, each built after ``torch.manual_seed(seed)``."""
    out = []
    for seed in range(seeds):
        torch.manual_seed(seed)
        out.append(make_algorithm(algo_cfg, OBS, ACT))
        out[-1].matmul_dtype = dtype
    return out


def default_config(name: str) -> dict:
    algo, overrides = CONFIGS[name]
    return OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[algo].config)) | overrides


def step_fn(algos: list[Algorithm], stacked: bool) -> Callable[[], None]:
    """One step of every seed of ``algos``: S single-seed updates, or one stacked update
    (each on a fresh copy of its batch: the losses write into their input)."""
    batches = [_batch() for _ in algos]
    if stacked:
        algo, stacked_batch = StackedAlgorithm.of(algos), torch.stack(batches)
        return lambda: algo.update(stacked_batch.clone())

    def sequential() -> None:
        for algo, batch in zip(algos, batches, strict=True):
            algo.update(batch.clone())

    return sequential


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=30, help="steps per timing (fp32)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds; the best is reported")
    parser.add_argument("--algos", nargs="*", default=list(CONFIGS), choices=list(CONFIGS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    entries = [
        (name, dtype, stacked)
        for name in args.algos
        for dtype in (None, torch.bfloat16)
        for stacked in (False, True)
    ]
    steps = {
        (name, dtype, stacked): step_fn(members(default_config(name), args.seeds, dtype), stacked)
        for name, dtype, stacked in entries
    }
    best = dict.fromkeys(entries, 0.0)
    emulated = emulates_bf16("cpu")  # bf16 GEMMs on the fp32 kernels (disa_iql.precision)
    for _ in range(args.repeats):
        for entry in entries:
            n = args.steps if entry[1] is None or emulated else max(2, args.steps // 10)
            steps[entry]()  # warm-up
            start = time.perf_counter()
            for _ in range(n):
                steps[entry]()
            best[entry] = max(best[entry], n * args.seeds / (time.perf_counter() - start))
    print(f"## Seed-stacked training, {args.seeds} seeds, one thread ({machine()})\n")
    print("| algorithm | precision | seeds | seed-steps/s | ratio to fp32, one seed per run |")
    print("|---|---|---|---:|---:|")
    for name, dtype, stacked in entries:
        rate, base = best[(name, dtype, stacked)], best[(name, None, False)]
        how = f"{args.seeds} stacked" if stacked else f"{args.seeds} x 1 (one per run)"
        precision = "bf16 (GEMMs on fp32 kernels)" if emulated else "bf16"
        precision = "fp32" if dtype is None else precision
        print(f"| {name} | {precision} | {how} | {rate:.1f} | {rate / base:.2f}x |")


if __name__ == "__main__":
    main()
