"""Training-curve figure of a run: periodic evaluation metrics against gradient steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

CURVES = (("eval_success_rate", "success rate"), ("eval_average_return", "average return"))


def plot_training_curves(path: Path, rows: list[dict[str, Any]], title: str = "") -> Path | None:
    """Success rate and average return (raw env rewards) of each periodic evaluation; ``None``
    when the run had no periodic evaluation."""
    evals = [r for r in rows if CURVES[0][0] in r]
    if not evals:
        return None
    fig = Figure(figsize=(9, 3.5))
    axes = fig.subplots(1, len(CURVES))
    steps = [r["step"] for r in evals]
    for ax, (key, label) in zip(axes, CURVES, strict=True):
        ax.plot(steps, [r[key] for r in evals], marker="o", ms=3)
        ax.set_xlabel("gradient step")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path
