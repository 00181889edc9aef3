"""Matplotlib drawings of rollouts: body shape, COM trajectory, goal with its success circle.

Each episode has one colour, shared by its COM path, its body and its goal. Outcome is drawn
twice over, so it reads without colour: a reached goal has a solid path and a filled success
circle (radius ``tolerance`` = 0.03 m), a missed one a dashed path and a hollow circle.
``outcome_legend`` explains this on an axes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

#: at most this many body shapes are drawn per path
MAX_BODIES = 3
#: success radius around each goal, m (envs.params.SnakeParams.goal_tolerance)
GOAL_TOLERANCE = 0.03


@dataclass
class RolloutArtists:
    """What ``draw_rollout`` added: the COM path, the goal circle and the body lines."""

    path: Line2D
    goal: Circle
    bodies: list[Line2D] = field(default_factory=list)


def path_colors(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` distinguishable RGBA colours (tab10 / tab20, evenly spaced hues beyond 20)."""
    if n <= 10:
        return [matplotlib.colormaps["tab10"](i) for i in range(n)]
    if n <= 20:
        return [matplotlib.colormaps["tab20"](i) for i in range(n)]
    return [matplotlib.colormaps["hsv"](i / n) for i in range(n)]


def draw_rollout(
    ax: Axes,
    com: np.ndarray,
    goal: np.ndarray,
    body: np.ndarray | None = None,
    success: bool | None = None,
    tolerance: float = GOAL_TOLERANCE,
    color: str | tuple | None = None,
    label: str | None = None,
) -> RolloutArtists:
    """Draw one episode on ``ax`` in one colour (``color``, else the axes' next one).

    Args:
        com: COM trajectory, m, [T, 2] (start included).
        goal: goal (x, y), m, [2]; drawn with its success circle of radius ``tolerance`` (m).
        body: body shape(s), m: [N, 2] (e.g. the final one) or [K, N, 2]; at most
            ``MAX_BODIES`` of the K are drawn, evenly spaced, the last one included.
        success: reached (solid path, filled circle) or missed (dashed path, hollow circle);
            ``None``: solid path, hollow circle.
    """
    style = "--" if success is False else "-"
    (path,) = ax.plot(com[:, 0], com[:, 1], style, lw=1.2, color=color, label=label)
    color = path.get_color()
    ax.plot(com[0, 0], com[0, 1], "o", ms=3, color=color)
    bodies = []
    if body is not None:
        shapes = np.asarray(body).reshape(-1, *np.shape(body)[-2:])
        pick = np.unique(np.linspace(len(shapes) - 1, 0, min(MAX_BODIES, len(shapes))).round())
        for k in pick.astype(int):
            bodies += ax.plot(shapes[k, :, 0], shapes[k, :, 1], lw=1.8, color=color, alpha=0.5)
    circle = Circle(tuple(goal), tolerance, fill=bool(success), edgecolor=color, lw=1.2)
    if success:
        circle.set_facecolor(to_rgba(color, 0.6))
    ax.add_patch(circle)
    ax.plot(goal[0], goal[1], "+", ms=5, color=color)
    return RolloutArtists(path, circle, bodies)


def outcome_legend(ax: Axes, body: bool = True, **kwargs) -> None:
    """A legend of the outcome encoding (and of the body line); ``kwargs`` go to ``ax.legend``
    (default: below the axes)."""
    grey = "0.35"
    handles = [
        Line2D(
            [],
            [],
            color=grey,
            ls="-",
            marker="o",
            ms=7,
            mfc=grey,
            label=f"reached: solid path, filled {GOAL_TOLERANCE} m goal circle",
        ),
        Line2D(
            [],
            [],
            color=grey,
            ls="--",
            marker="o",
            ms=7,
            mfc="none",
            label="missed: dashed path, hollow goal circle",
        ),
    ]
    if body:
        handles.append(Line2D([], [], color=grey, lw=1.8, alpha=0.5, label="final body shape"))
    handles.append(Line2D([], [], color=grey, ls="", marker="+", label="goal (same colour)"))
    options = {"loc": "upper center", "bbox_to_anchor": (0.5, -0.12), "ncol": 2, "fontsize": 7}
    ax.legend(handles=handles, **{**options, **kwargs})


def save_rollouts_png(
    path: str | Path,
    coms: Sequence[np.ndarray],
    goals: np.ndarray,
    bodies: Sequence[np.ndarray] | None = None,
    successes: Sequence[bool] | None = None,
    title: str = "",
) -> Path:
    """Draw several episodes on one square plot (metres), each in its own colour, with the
    outcome legend, and save it as a PNG; return its path.

    Args:
        coms: per episode a COM path [T_i, 2], m. goals: [E, 2], m.
        bodies: per episode a body shape [N, 2] or a few [K, N, 2], m.
        successes: per episode whether the goal was reached.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(6, 6))
    ax = fig.subplots()
    for i, (com, color) in enumerate(zip(coms, path_colors(len(coms)), strict=True)):
        draw_rollout(
            ax,
            com,
            goals[i],
            body=None if bodies is None else bodies[i],
            success=None if successes is None else bool(successes[i]),
            color=color,
        )
    if successes is not None:
        reached = int(np.sum(np.asarray(successes, dtype=bool)))
        title = f"{title}\n" if title else ""
        title += f"{reached} of {len(coms)} goals reached"
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    outcome_legend(ax, body=bodies is not None)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    return path


def figure_to_rgb(fig: Figure) -> np.ndarray:
    """Rasterise a figure to an RGB uint8 array [H, W, 3] (through an Agg canvas, attached to
    the figure unless it already has one)."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
