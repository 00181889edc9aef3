"""bf16 against fp32 on results: success of finished runs trained with
``experiment.precision=bf16`` beside the same grid in fp32, mean and 95 % bootstrap CI over
seeds, and the bf16 - fp32 difference with its CI. Also the measured training rates and how
the bf16 runs' GEMMs ran (``bf16_gemms`` of their ``results.json``).

    .venv/bin/python benchmarks/compare_precision.py --fp32 multirun/train/laptop \
        --bf16 multirun/train/laptop/baselines/precision-bf16 [--seeds 0,1,2] \
        [--out results/PRECISION.md]

Prints a markdown report (and writes it with ``--out FILE``, embedding the hand-written
``PRECISION_NOTES.md`` beside it). A row whose difference CI excludes 0 says bf16 changes the
result; bf16 may become a default only where every CI includes 0 (issue 14).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from disa_iql.algorithms import algo_label
from disa_iql.reproduce.collect import Cell, CellRuns, collect
from disa_iql.reproduce.stats import bootstrap_ci, bootstrap_diff
from disa_iql.runinfo import code_version, machine

CELLS = [(task, algo) for task in ("in_dist", "ood") for algo in ("bc", "iql", "disa_iql")]
METRICS = (("success_rate", "success"), ("right_success_rate", "unseen half"))


def _fmt(values: np.ndarray) -> str:
    est = bootstrap_ci(100 * values)
    return f"{est.mean:.1f} [{est.low:.1f}, {est.high:.1f}]"


def _steps_per_second(runs) -> float:
    rates = [r.config["experiment"]["steps"] / r.train_s for r in runs if r.train_s > 0]
    return float(np.mean(rates)) if rates else float("nan")


def pairs(fp32_dir: Path, bf16_dir: Path, seeds: list[int],
          penalty: str = "count") -> dict[Cell, tuple[CellRuns, CellRuns]]:  # fmt: skip
    """``(fp32, bf16)`` finished runs of every cell of :data:`CELLS`."""
    cells = [Cell(task, algo, penalty) for task, algo in CELLS]
    fp32, bf16 = collect(fp32_dir, cells, seeds), collect(bf16_dir, cells, seeds)
    return {cell: (fp32[cell], bf16[cell]) for cell in cells}


def table(found: dict[Cell, tuple[CellRuns, CellRuns]]) -> str:
    """The markdown comparison of every cell with runs on both sides."""
    lines = ["| task | algo | metric | fp32 [95% CI] | bf16 [95% CI] | bf16 - fp32 [95% CI] "
             "| seeds fp32 / bf16 | steps/s fp32 / bf16 |", "|" + "---|" * 8]  # fmt: skip
    for cell, (a, b) in found.items():
        task, algo = cell.task, cell.algo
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


def reading(found: dict[Cell, tuple[CellRuns, CellRuns]]) -> list[str]:
    """Generated: per cell and metric whether the bf16 - fp32 CI excludes 0, and the verdict,
    over the cells with every seed finished on both sides."""
    lines, changed, compared = [], [], 0
    for cell, (a, b) in found.items():
        task, algo = cell.task, cell.algo
        if a.missing or b.missing:  # a partial cell is in the table, not in the verdict
            n_seeds = len(a.runs) + len(a.missing)
            lines.append(f"- {task} {algo_label(algo)}: not compared (fp32 {len(a.runs)}, "
                         f"bf16 {len(b.runs)} of {n_seeds} finished runs)")  # fmt: skip
            continue
        for key, name in METRICS:
            if key in a.runs[0].metrics and key in b.runs[0].metrics:
                compared += 1
                diff = bootstrap_diff(100 * b.values(key), 100 * a.values(key))
                if diff.low > 0 or diff.high < 0:
                    changed.append(f"{task} {algo_label(algo)} {name} ({diff.mean:+.1f})")
    if changed:
        lines.append(f"- **bf16 changes the result** (CI of bf16 - fp32 excludes 0): "
                     f"{'; '.join(changed)}. bf16 does not become a default there.")  # fmt: skip
    elif compared:
        lines.append(f"- In all {compared} compared metrics the CI of bf16 - fp32 includes 0: "
                     "no change of the result by bf16 is resolved.")  # fmt: skip
    return lines


def gemm_paths(bf16_dir: Path) -> str:
    """How the bf16 runs' GEMMs ran (``bf16_gemms`` of their ``results.json``), counted."""
    paths = Counter(json.loads(f.read_text()).get("bf16_gemms", "not recorded")
                    for f in sorted(bf16_dir.glob("*/*/results.json")))  # fmt: skip
    return ", ".join(f"{n} runs {path}" for path, n in sorted(paths.items())) or "no runs"


def report(fp32_dir: Path, bf16_dir: Path, seeds: list[int], command: str,
           notes_file: Path | None = None) -> str:  # fmt: skip
    """The full markdown report: header, table, generated reading and the hand notes."""
    found = pairs(fp32_dir, bf16_dir, seeds)
    lines = ["# bf16 against fp32 on results (issue 14)", "",
             f"Generated {datetime.now(UTC):%Y-%m-%d %H:%M} UTC by `{command}`, code version "
             f"`{code_version()}`, on {machine()}.", "",
             f"fp32 runs: `{fp32_dir}`; bf16 runs: `{bf16_dir}` ({gemm_paths(bf16_dir)}); "
             f"seeds {seeds}. Mean over seeds and the 95 % percentile-bootstrap CI; the "
             "difference is bf16 - fp32 in points, its CI from independent resamples; steps/s is "
             "each run's recorded training rate, on the machine it ran on.", "",
             table(found), "", "Reading (generated):", "", *reading(found), ""]  # fmt: skip
    if notes_file is not None and notes_file.exists():
        lines += ["## Notes (hand-written, `PRECISION_NOTES.md`; check them against the "
                  "numbers above)", "", notes_file.read_text().strip(), ""]  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fp32", type=Path, required=True, help="sweep dir of the fp32 runs")
    parser.add_argument("--bf16", type=Path, required=True, help="sweep dir of the bf16 runs")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    command = "python benchmarks/compare_precision.py " + " ".join(sys.argv[1:])
    notes_file = args.out.parent / "PRECISION_NOTES.md" if args.out else None
    seeds = [int(s) for s in args.seeds.split(",")]
    text = report(args.fp32, args.bf16, seeds, command, notes_file)
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
