"""Gradient steps per second of our BC and IQL against d3rlpy 2.8.1's, measured alone.

Ours: ``algo.update(buffer.sample())`` of the training app's algorithm and replay buffer (the
project defaults, batch 256, 2 x 256), after a warm-up, on one thread. d3rlpy: its ``fit``
loop (sampling included) on the same dataset file with the same preprocessing, one thread,
run by ``benchmarks/d3rlpy_worker.py`` in ``.venv-crosscheck`` (its ``steps_per_second``).
Run it on a quiet machine; it prints a Markdown table with the ratio ours / d3rlpy:

    .venv/bin/python benchmarks/bench_crosscheck_speed.py [--dataset DIR] [--steps 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from disa_iql.data import open_dataset
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.checkpoint import RunMeta, build_algorithm
from disa_iql.train.config import apply_experiment_learning_rate
from disa_iql.train.seed_run import make_buffer

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "benchmarks" / "d3rlpy_worker.py"


def ours_steps_per_second(dataset: Path, algo_name: str, steps: int) -> float:
    """Steps/s of our ``algo_name`` update loop (sampling included), defaults of the laptop
    schedule."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        overrides = [f"algo={algo_name}", f"task.dataset={dataset}", "experiment=laptop"]
        cfg = compose("train", overrides=[*overrides, "device=cpu"])
    apply_experiment_learning_rate(cfg)
    ds = open_dataset(dataset, checksums=False)
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    algo = build_algorithm(RunMeta.from_dataset(config, ds), torch.device("cpu"))
    buffer, _ = make_buffer(ds, algo, cfg, torch.device("cpu"), torch.Generator().manual_seed(0))
    for _ in range(50):  # warm-up
        algo.update(buffer.sample())
    start = time.perf_counter()
    for _ in range(steps):
        algo.update(buffer.sample())
    return steps / (time.perf_counter() - start)


def d3rlpy_steps_per_second(python: Path, dataset: Path, algo_name: str, steps: int) -> float:
    """Steps/s of d3rlpy's ``fit`` for ``steps`` steps (the worker's own measurement)."""
    with tempfile.TemporaryDirectory() as out:
        command = [
            str(python),
            str(WORKER),
            "--dataset",
            str(dataset),
            "--algo",
            algo_name,
            "--seed",
            "0",
            "--steps",
            str(steps),
            "--out",
            out,
        ]
        subprocess.run(command, check=True, capture_output=True)
        return float(json.loads((Path(out) / "result.json").read_text())["steps_per_second"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, default=ROOT / "data" / "default" / "ood")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument(
        "--crosscheck-python", type=Path, default=ROOT / ".venv-crosscheck" / "bin" / "python"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    rows = []
    for algo_name in ("bc", "iql"):
        ours = ours_steps_per_second(args.dataset.resolve(), algo_name, args.steps)
        theirs = d3rlpy_steps_per_second(
            args.crosscheck_python, args.dataset.resolve(), algo_name, args.steps
        )
        rows.append(f"| {algo_name} | {ours:.0f} | {theirs:.0f} | {ours / theirs:.2f} |")
    print(
        f"{args.steps} gradient steps, batch 256, one thread; load average {load:.1f} -> "
        f"{os.getloadavg()[0]:.1f}\n"
    )
    print(
        "| algo | ours (steps/s) | d3rlpy 2.8.1 (steps/s) | ours / d3rlpy |\n|---|---:|---:|---:|"
    )
    print("\n".join(rows))


if __name__ == "__main__":
    main()
