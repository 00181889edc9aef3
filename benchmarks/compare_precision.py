"""bf16 against fp32 on results: success of finished runs trained with
``experiment.precision=bf16`` beside the same grid in fp32, mean and 95 % bootstrap CI over
seeds, and the bf16 - fp32 difference with its CI. Also the measured training rates.

    .venv/bin/python benchmarks/compare_precision.py --fp32 multirun/train/laptop \
        --bf16 multirun/train/laptop/baselines/precision-bf16 [--seeds 0,1,2]

Prints a markdown table (and writes it with ``--out FILE``). A row whose difference CI
excludes 0 says bf16 changes the result; bf16 may become a default only where every CI
includes 0 (issue 14).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from disa_iql.algorithms import algo_label
from disa_iql.reproduce.collect import Cell, collect
from disa_iql.reproduce.stats import bootstrap_ci, bootstrap_diff

CELLS = [(task, algo) for task in ("in_dist", "ood") for algo in ("bc", "iql", "disa_iql")]
METRICS = (("success_rate", "success"), ("right_success_rate", "unseen half"))


def _fmt(values: np.ndarray) -> str:
    est = bootstrap_ci(100 * values)
    return f"{est.mean:.1f} [{est.low:.1f}, {est.high:.1f}]"


def _steps_per_second(runs) -> float:
    rates = [r.config["experiment"]["steps"] / r.train_s for r in runs if r.train_s > 0]
    return float(np.mean(rates)) if rates else float("nan")


def table(fp32_dir: Path, bf16_dir: Path, seeds: list[int], penalty: str = "count") -> str:
    """The markdown comparison of every cell of :data:`CELLS` with runs on both sides."""
    lines = ["| task | algo | metric | fp32 [95% CI] | bf16 [95% CI] | bf16 - fp32 [95% CI] "
             "| seeds fp32 / bf16 | steps/s fp32 / bf16 |", "|" + "---|" * 8]  # fmt: skip
    for task, algo in CELLS:
        cell = Cell(task, algo, penalty)
        a, b = collect(fp32_dir, [cell], seeds)[cell], collect(bf16_dir, [cell], seeds)[cell]
        if not a.runs or not b.runs:
            continue
        speed = f"{_steps_per_second(a.runs):.0f} / {_steps_per_second(b.runs):.0f}"
        for key, name in METRICS:
            if key not in a.runs[0].metrics:
                continue
            x, y = a.values(key), b.values(key)
            diff = bootstrap_diff(100 * y, 100 * x)
            lines.append(
                f"| {task} | {algo_label(algo)} | {name} | {_fmt(x)} | {_fmt(y)} "
                f"| {diff.mean:+.1f} [{diff.low:+.1f}, {diff.high:+.1f}] "
                f"| {len(a.runs)} / {len(b.runs)} | {speed} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fp32", type=Path, required=True, help="sweep dir of the fp32 runs")
    parser.add_argument("--bf16", type=Path, required=True, help="sweep dir of the bf16 runs")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    text = table(args.fp32, args.bf16, [int(s) for s in args.seeds.split(",")])
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
