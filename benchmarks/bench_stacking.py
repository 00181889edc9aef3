"""What stacking seeds along a leading axis buys on this CPU, before any training code uses it.

An IQL-sized step (actor, two critics and V, 2 x 256 MLPs, batch 256; forward, backward and
one fused Adam step) with every network's parameters stacked along a leading seed axis of S
seeds and applied with ``baddbmm``, so S seeds are S times larger matmuls. Reports the
aggregate seed-steps/s for S = 1 and S = 5, in fp32 and under bf16 autocast, on one thread
(the grid's jobs), each against fp32 S = 1 measured in the same process. The issue's premise
(AMX bf16 tiles: 5 stacked seeds in bf16 at 2x the fp32 single-seed rate) is checked here.

    .venv/bin/python benchmarks/bench_stacking.py [--steps 100] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import torch
from torch import Tensor
from torch.nn import functional as F

from disa_iql.runinfo import machine

OBS, ACT, HIDDEN, BATCH = 11, 5, 256, 256


def _mlp(seeds: int, sizes: tuple[int, ...]) -> list[Tensor]:
    """Weights ``[S, out, in]`` then biases ``[S, 1, out]`` of a stacked MLP."""
    pairs = list(zip(sizes[:-1], sizes[1:], strict=True))
    weights = [torch.randn(seeds, o, i).mul_(i**-0.5).requires_grad_() for i, o in pairs]
    return weights + [torch.zeros(seeds, 1, o, requires_grad=True) for _, o in pairs]


def _forward(params: list[Tensor], x: Tensor) -> Tensor:
    n = len(params) // 2
    for k, (w, b) in enumerate(zip(params[:n], params[n:], strict=True)):
        x = torch.baddbmm(b, x, w.transpose(-1, -2))
        if k < n - 1:
            x = F.relu(x)
    return x


def iql_sized_step(seeds: int) -> Callable[[], None]:
    """One step of S stacked seeds: actor MSE, two critics and V by expectile-free MSE (the
    matmul shapes of IQL, which is what the rate depends on)."""
    actor = _mlp(seeds, (OBS, HIDDEN, HIDDEN, ACT))
    critics = _mlp(2 * seeds, (OBS + ACT, HIDDEN, HIDDEN, 1))
    value = _mlp(seeds, (OBS, HIDDEN, HIDDEN, 1))
    optimizer = torch.optim.Adam(actor + critics + value, lr=1e-4, fused=True)
    obs, act = torch.randn(seeds, BATCH, OBS), torch.rand(seeds, BATCH, ACT) * 2 - 1
    q_in = torch.cat([obs, act], -1).repeat_interleave(2, 0)

    def step() -> None:
        q = _forward(critics, q_in).view(seeds, 2, BATCH)
        v = _forward(value, obs)[..., 0]
        loss = ((_forward(actor, obs) - act) ** 2).mean() + ((q - 1) ** 2).mean()
        loss = loss + ((v - q.detach().min(1).values) ** 2).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3, help="rounds; the best is reported")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    entries = [(s, dtype) for dtype in (None, torch.bfloat16) for s in (1, 5)]
    steps = {e: iql_sized_step(e[0]) for e in entries}
    best = dict.fromkeys(entries, 0.0)
    for _ in range(args.repeats):
        for entry in entries:
            seeds, dtype = entry
            n = args.steps if dtype is None else max(3, args.steps // 10)
            with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
                steps[entry]()
                start = time.perf_counter()
                for _ in range(n):
                    steps[entry]()
            best[entry] = max(best[entry], n * seeds / (time.perf_counter() - start))
    base = best[(1, None)]
    print(f"## Seed stacking, IQL-sized step, one thread ({machine()})\n")
    print("| precision | seeds stacked | seed-steps/s | ratio to fp32, 1 seed |")
    print("|---|---|---|---|")
    for (seeds, dtype), rate in best.items():
        name = "fp32" if dtype is None else "bf16 autocast"
        print(f"| {name} | {seeds} | {rate:.0f} | {rate / base:.2f}x |")


if __name__ == "__main__":
    main()
