"""Simulator throughput: env-steps/s of the batched torch env vs a per-env NumPy baseline.

One env-step is one RL step (20 physics substeps). The baseline is ``envs.numpy_reference``
(float64, one env at a time, vectorised over body elements only): B envs cost B times one env,
so its rate does not depend on B. A second table: the compiled physics
(``compile_physics=True``) against the eager path at the same B, float32, same process.
Usage: ``python benchmarks/bench_env.py [--threads 2]``.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from envs import SoftSnakeEnv
from envs.numpy_reference import NumpySnake


def time_it(fn, min_time: float, min_reps: int = 3) -> float:
    """Seconds per call of ``fn`` (after one warm-up call), repeated for at least ``min_time``."""
    fn()
    reps, start = 0, time.perf_counter()
    while reps < min_reps or time.perf_counter() - start < min_time:
        fn()
        reps += 1
    return (time.perf_counter() - start) / reps


def numpy_rate(min_time: float) -> float:
    """Env-steps/s of the NumPy baseline (one env, random actions, goal out of reach)."""
    snake, rng = NumpySnake(), np.random.default_rng(0)
    snake.reset(np.array([50.0, 50.0]))
    return 1.0 / time_it(lambda: snake.step(8 * rng.uniform(0, 1, 4), 1.0), min_time, 20)


def torch_rate(
    batch: int, dtype: torch.dtype, device: str, min_time: float, compile_physics: bool = False
) -> float:
    """Env-steps/s of ``SoftSnakeEnv.step`` for B = ``batch`` envs (goals out of reach); the
    warm-up call compiles when ``compile_physics``."""
    env = SoftSnakeEnv(
        batch, dtype=dtype, device=device, seed=0, max_steps=10**9, compile_physics=compile_physics
    )  # never done: no frozen envs
    td = env.reset()
    td["goal"] = torch.full((batch, 2), 50.0, dtype=dtype, device=device)
    td = env.reset(td)
    td["action"] = env.action_spec.rand()

    def step() -> None:
        env.step(td)
        if device == "cuda":
            torch.cuda.synchronize()

    return batch / time_it(step, min_time)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--min-time", type=float, default=2.0, help="seconds per measurement")
    parser.add_argument("--compiled-batch-sizes", type=int, nargs="*", default=[1024, 4096])
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    base = numpy_rate(args.min_time)
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    print(
        f"## Simulator env-steps/s ({platform.processor() or platform.machine()}, "
        f"{args.threads} torch threads, torch {torch.__version__})\n"
    )
    print(f"NumPy float64 per-env baseline: {base:,.0f} env-steps/s (independent of B)\n")
    print("| device | B | torch float32 | x baseline | torch float64 | x baseline |")
    print("|---|---:|---:|---:|---:|---:|")
    for device in devices:
        for batch in args.batch_sizes:
            f32 = torch_rate(batch, torch.float32, device, args.min_time)
            f64 = torch_rate(batch, torch.float64, device, args.min_time)
            cells = [
                device,
                batch,
                f"{f32:,.0f}",
                f"{f32 / base:.1f}",
                f"{f64:,.0f}",
                f"{f64 / base:.1f}",
            ]
            print("| " + " | ".join(map(str, cells)) + " |")
    if args.compiled_batch_sizes:
        print("\n| device | B | eager float32 | compiled float32 | x eager |")
        print("|---|---:|---:|---:|---:|")
    for device in devices:
        for batch in args.compiled_batch_sizes:
            eager = torch_rate(batch, torch.float32, device, args.min_time)
            compiled = torch_rate(batch, torch.float32, device, args.min_time, compile_physics=True)
            print(
                f"| {device} | {batch} | {eager:,.0f} | {compiled:,.0f} | {compiled / eager:.2f} |"
            )


if __name__ == "__main__":
    main()
