"""Matplotlib drawings of rollouts: body shape, COM trajectory, goal with its success circle."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402


def draw_rollout(
    ax: Axes,
    com: np.ndarray,
    goal: np.ndarray,
    body: np.ndarray | None = None,
    success: bool | None = None,
    tolerance: float = 0.03,
    color: str | None = None,
    label: str | None = None,
) -> None:
    """Draw one episode on ``ax``.

    Args:
        com: COM trajectory, m, [T, 2] (start included).
        goal: goal (x, y), m, [2]; drawn with a circle of radius ``tolerance`` (m).
        body: element positions of the final body shape, m, [N, 2] (optional).
        success: colours the goal circle green (reached) or red (missed) when given.
    """
    (line,) = ax.plot(com[:, 0], com[:, 1], lw=1.2, color=color, label=label)
    ax.plot(com[0, 0], com[0, 1], "o", ms=3, color=line.get_color())
    if body is not None:
        ax.plot(body[:, 0], body[:, 1], lw=1.8, color=line.get_color(), alpha=0.6)
    edge = "k" if success is None else ("tab:green" if success else "tab:red")
    ax.add_patch(plt.Circle(tuple(goal), tolerance, fill=False, color=edge, lw=1.2))
    ax.plot(goal[0], goal[1], "x", ms=4, color=edge)


def save_rollouts_png(
    path: str | Path,
    coms: Sequence[np.ndarray],
    goals: np.ndarray,
    bodies: Sequence[np.ndarray] | None = None,
    successes: Sequence[bool] | None = None,
    title: str = "",
) -> Path:
    """Draw several episodes on one square plot (metres) and save it as a PNG; return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 6))
    for i, com in enumerate(coms):
        draw_rollout(
            ax,
            com,
            goals[i],
            body=None if bodies is None else bodies[i],
            success=None if successes is None else bool(successes[i]),
        )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def figure_to_rgb(fig: plt.Figure) -> np.ndarray:
    """Rasterise a figure to an RGB uint8 array [H, W, 3]."""
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
