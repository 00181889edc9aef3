"""Trajectory figures (envs.render): one colour per episode, outcome legend, PNG written."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import to_rgba

from envs.render import MAX_BODIES, draw_rollout, outcome_legend, path_colors, save_rollouts_png


def _episode(angle: float, n: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A straight COM path [n, 2] towards a goal at 0.5 m, the goal [2], K=5 bodies [5, 8, 2]."""
    goal = 0.5 * np.array([np.cos(angle), np.sin(angle)])
    com = np.linspace(0, 1, n)[:, None] * goal
    body = com[-1] + np.linspace(-0.1, 0.1, 8)[:, None] * np.array([1.0, 0.0])
    return com, goal, np.stack([body] * 5)


def test_goal_and_path_share_a_colour_and_outcome_sets_line_and_fill():
    fig, ax = plt.subplots()
    colors = path_colors(4)
    for i, success in enumerate([True, False, True, None]):
        com, goal, bodies = _episode(i)
        art = draw_rollout(ax, com, goal, body=bodies, success=success, color=colors[i])
        rgba = to_rgba(art.path.get_color())
        assert rgba == to_rgba(colors[i])
        assert to_rgba(art.goal.get_edgecolor()) == rgba
        assert all(to_rgba(b.get_color()) == rgba for b in art.bodies)
        assert len(art.bodies) == MAX_BODIES
        assert art.goal.radius == 0.03 and tuple(art.goal.center) == tuple(goal)
        assert art.path.get_linestyle() == ("--" if success is False else "-")
        assert art.goal.get_fill() == bool(success)
    outcome_legend(ax)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(t.startswith("reached") for t in labels) and any("missed" in t for t in labels)
    plt.close(fig)


def test_save_rollouts_png_writes_the_figure(tmp_path):
    episodes = [_episode(a) for a in np.linspace(0, 6, 24)]
    png = save_rollouts_png(
        tmp_path / "t.png",
        [e[0] for e in episodes],
        np.stack([e[1] for e in episodes]),
        bodies=[e[2][-1] for e in episodes],
        successes=[i % 3 != 0 for i in range(24)],
        title="two dozen episodes",
    )
    assert png.stat().st_size > 10_000
    assert len(set(path_colors(24))) == 24
