"""Gradient steps per second of every offline algorithm vs a plain-PyTorch IQL.

Batch 256, 2 x 256 MLPs, CPU, ``--threads`` threads (2 by default). One step = loss forward,
backward, optimiser step and target update, as in training. Prints a markdown table.

    .venv/bin/python benchmarks/bench_losses.py [--steps 200] [--warmup 20] [--cql-steps 10]
"""

from __future__ import annotations

import argparse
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

from disa_iql.algorithms import Algorithm, make_algorithm  # noqa: E402
from disa_iql.config import ALGO_SCHEMAS, PENALTY_SCHEMAS  # noqa: E402
from disa_iql.losses import FusedIQLLoss  # noqa: E402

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


def _rate(step: Callable[[], object], steps: int, warmup: int) -> float:
    for _ in range(warmup):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - start)


def _algorithm(name: str, penalty: str | None = None) -> Algorithm:
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGO_SCHEMAS[name]))
    pen = (
        OmegaConf.to_container(OmegaConf.structured(PENALTY_SCHEMAS[penalty])) if penalty else None
    )
    return make_algorithm(cfg, OBS, ACT, pen)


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
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    warnings.filterwarnings("ignore")
    batch = _batch()

    plain = PlainIQL(OBS, ACT)
    tensors = (
        batch["observation"],
        batch["action"],
        batch["next", "reward"],
        batch["next", "observation"],
        batch["next", "terminated"],
    )
    rows: list[tuple[str, float]] = [
        (
            "plain PyTorch IQL (baseline)",
            _rate(lambda: plain.update(*tensors), args.steps, args.warmup),
        )
    ]
    entries = [("BC (BCLoss)", _algorithm("bc"), args.steps)]
    entries.append(("CQL (CQLLoss, 50 actions)", _algorithm("cql"), args.cql_steps))
    entries.append(("IQL, stock torchrl IQLLoss.forward", _torchrl_iql(), args.steps))
    entries.append(("IQL (FusedIQLLoss)", _algorithm("iql"), args.steps))
    for penalty in PENALTY_SCHEMAS:
        entries.append(
            (f"DiSA-IQL, penalty={penalty}", _algorithm("disa_iql", penalty), args.steps)
        )
    for label, algo, steps in entries:
        warm = min(args.warmup, max(2, steps // 5))
        rows.append((label, _rate(lambda a=algo: a.update(batch.clone()), steps, warm)))

    base = rows[0][1]
    ours = dict(rows)["IQL (FusedIQLLoss)"]
    print(f"\nGradient steps/s, batch {BATCH}, 2 x 256 MLPs, {args.threads} CPU threads\n")
    print("| algorithm | steps/s | vs plain IQL | vs our IQL |")
    print("|---|---:|---:|---:|")
    for label, rate in rows:
        print(f"| {label} | {rate:.1f} | {rate / base:.2f} | {rate / ours:.2f} |")


if __name__ == "__main__":
    main()
