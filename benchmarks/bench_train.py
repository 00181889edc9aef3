"""Evaluation time of 500 episodes and wall time of a default DiSA-IQL training run (CPU).

Evaluation: the default 2 x 256 actor (untrained, so every episode runs the full 150 steps:
the worst case) on the 500 fixed goals in one batched env. Training: ``--steps`` gradient
steps of the default DiSA-IQL (count penalty, batch 256) on a dataset, sampled from its
replay buffer exactly as ``python -m disa_iql.train`` does; the 60 000-step run is
extrapolated as setup + 60 000 x step time + 12 periodic evaluations on 100 goals + the final
evaluation on 500 goals (experiment=default). Prints a markdown table and the load average.

    .venv/bin/python benchmarks/bench_train.py --dataset data/in_dist [--steps 2000] [--threads 1]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from disa_iql.data import open_dataset
from disa_iql.evaluate import evaluate_policy
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.checkpoint import RunMeta, build_algorithm, env_policy
from disa_iql.train.seed_run import make_buffer

DEFAULT_STEPS, DEFAULT_EVALS = 60_000, 60_000 // 5_000


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=2_000)
    parser.add_argument("--threads", type=int, default=1)  # the app default
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load_before = os.getloadavg()[0]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", [f"task.dataset={args.dataset.resolve()}", "device=cpu"])
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)

    start = time.perf_counter()
    ds = open_dataset(args.dataset)
    meta = RunMeta.from_dataset(config, ds)
    algo = build_algorithm(meta, torch.device("cpu"))
    buffer, _ = make_buffer(ds, algo, cfg, torch.device("cpu"), torch.Generator().manual_seed(0))
    setup_s = time.perf_counter() - start

    for _ in range(20):  # warm-up
        algo.update(buffer.sample())
    train_s = _timed(lambda: [algo.update(buffer.sample()) for _ in range(args.steps)])
    policy = env_policy(algo, meta, torch.device("cpu"))
    eval100_s = _timed(lambda: evaluate_policy(policy, n_goals=100))
    eval500_s = _timed(lambda: evaluate_policy(policy, n_goals=500))
    step_s = train_s / args.steps
    total_s = setup_s + DEFAULT_STEPS * step_s + DEFAULT_EVALS * eval100_s + eval500_s

    print(
        f"dataset {ds!r}, {args.threads} threads, load average {load_before:.1f} -> "
        f"{os.getloadavg()[0]:.1f}\n"
    )
    print("| measurement | time |\n|---|---|")
    print(
        f"| setup: open + validate dataset, fit counts ({len(ds):,} transitions) | "
        f"{setup_s:.1f} s |"
    )
    print(
        f"| {args.steps} DiSA-IQL gradient steps (batch 256, sampling included) | "
        f"{train_s:.1f} s ({1 / step_s:.0f} steps/s) |"
    )
    print(f"| evaluation, 100 episodes x 150 steps | {eval100_s:.1f} s |")
    print(f"| evaluation, 500 episodes x 150 steps | {eval500_s:.1f} s |")
    print(
        f"| default run (60 000 steps, 12 x 100-goal + final 500-goal evaluations), "
        f"extrapolated | {total_s / 60:.0f} min |"
    )


if __name__ == "__main__":
    main()
