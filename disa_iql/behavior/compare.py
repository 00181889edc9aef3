"""Learning curves of behaviour runs: ``python -m disa_iql.behavior.compare RUN_DIR ... --out PNG``.

Plots the evaluation success rate (500 fixed goals) against env steps from each run's
``metrics.csv`` and prints the curves side by side, over the env steps all runs reached.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from matplotlib.figure import Figure

from disa_iql.errors import output_errors, reported_errors


def read_curve(run_dir: Path) -> tuple[list[int], list[float]]:
    """(env steps, success rate) of every evaluation in ``run_dir/metrics.csv``."""
    with (run_dir / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{run_dir / 'metrics.csv'} has no evaluation rows yet")
    return [int(r["env_steps"]) for r in rows], [float(r["success_rate"]) for r in rows]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("runs", type=Path, nargs="+", help="behaviour run directories")
    parser.add_argument("--labels", nargs="+", help="legend labels (default: directory names)")
    parser.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = parser.parse_args(argv)
    labels = args.labels or [r.name for r in args.runs]
    curves = {label: read_curve(run) for label, run in zip(labels, args.runs, strict=True)}
    common = min(steps[-1] for steps, _ in curves.values())

    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    for label, (steps, success) in curves.items():
        kept = [(s, v) for s, v in zip(steps, success, strict=True) if s <= common]
        ax.plot(*zip(*kept, strict=True), marker="o", ms=3, label=label)
    ax.axhline(0.95, color="grey", ls="--", lw=1, label="95 % bar")
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate (500 goals)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with reported_errors(), output_errors(f"the figure {args.out}", "choose another --out"):
        args.out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.out, dpi=120)

    print("| env steps | " + " | ".join(labels) + " |")
    print("|---:|" + "---:|" * len(labels))
    for i, step in enumerate(curves[labels[0]][0]):
        if step > common:
            break
        cells = [f"{curves[label][1][i]:.3f}" for label in labels if i < len(curves[label][1])]
        print(f"| {step:,} | " + " | ".join(cells) + " |")
    for label, (_, success) in curves.items():
        print(f"best {label}: {max(success):.3f}")
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
