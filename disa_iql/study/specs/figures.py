"""The figures of the tables study: goal regions, training curves, trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Wedge

from disa_iql.algorithms import algo_label, algorithm_spec
from disa_iql.evaluate import evaluation_goals
from disa_iql.study.records import CellRuns, load_trajectories
from disa_iql.study.render import save_figure
from envs.goals import GOAL_REGIONS
from envs.render import draw_rollout, outcome_legend

#: training-data goal region of each task (docs/design.md section 3.6)
TASK_REGIONS = {"in_dist": "full", "ood": "left"}
TASK_LABELS = {"in_dist": "in-distribution", "ood": "out-of-distribution"}
CURVES = (
    ("eval_success_rate", "success rate (%)", 100.0),
    ("eval_average_return", "average return", 1.0),
)


def plot_goal_regions(
    path: Path, tasks: list[str], n_goals: int, radius_range: tuple[float, float] = (0.3, 0.8)
) -> Path:
    """Per task: the goal region of its training data (shaded) and the ``n_goals`` fixed
    evaluation goals, marked seen (inside the data's region) or unseen."""
    goals = evaluation_goals(n_goals).numpy()
    fig = Figure(figsize=(4.6 * len(tasks), 4.6))
    axes = fig.subplots(1, len(tasks), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        start, width = GOAL_REGIONS[TASK_REGIONS[task]]
        ax.add_patch(
            Wedge(
                (0, 0),
                radius_range[1],
                np.degrees(start),
                np.degrees(start + width),
                width=radius_range[1] - radius_range[0],
                color="tab:blue",
                alpha=0.15,
                label="training-data goals",
            )
        )
        seen = np.ones(len(goals), bool) if TASK_REGIONS[task] == "full" else goals[:, 0] < 0
        ax.scatter(*goals[seen].T, s=6, c="tab:blue", label="test goal, seen region")
        if (~seen).any():
            ax.scatter(*goals[~seen].T, s=6, c="tab:orange", label="test goal, unseen region")
        ax.plot(0, 0, "k^", ms=7, label="start")
        ax.set(
            aspect="equal",
            xlim=(-0.9, 0.9),
            ylim=(-0.9, 0.9),
            xlabel="x (m)",
            ylabel="y (m)",
            title=f"{TASK_LABELS.get(task, task)}: {len(goals)} test goals",
        )
        ax.legend(loc="lower right", fontsize=7)
        ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_training_curves(path: Path, by_task: dict[str, list[CellRuns]]) -> Path:
    """Periodic evaluations against gradient steps: mean over seeds, band = min to max."""
    tasks = list(by_task)
    fig = Figure(figsize=(10, 3.6 * len(tasks)))
    axes = fig.subplots(len(tasks), len(CURVES), squeeze=False)
    for row, task in zip(axes, tasks, strict=True):
        for ax, (key, label, scale) in zip(row, CURVES, strict=True):
            for cell_runs in by_task[task]:
                curves = [r.curve for r in cell_runs.runs if r.curve]
                if not curves:
                    continue
                n = min(len(c) for c in curves)
                steps = np.array([p["step"] for p in curves[0][:n]])
                values = np.array([[p[key] * scale for p in c[:n]] for c in curves])
                algo = cell_runs.algo
                color = algorithm_spec(algo).color
                ax.plot(steps, values.mean(0), label=algo_label(algo), color=color)
                ax.fill_between(steps, values.min(0), values.max(0), alpha=0.2, color=color)
            ax.set(xlabel="gradient step", ylabel=label, title=f"{TASK_LABELS.get(task, task)}")
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=8)
    fig.suptitle("Periodic evaluation during training (mean over seeds, band: min to max)")
    return save_figure(fig, path)


def plot_trajectories(
    path: Path, by_task: dict[str, list[CellRuns]], n_episodes: int
) -> Path | None:
    """Rows: tasks; columns: algorithms. Each panel: ``n_episodes`` final-evaluation episodes of
    the algorithm's first seed, the same goals in every panel; goal and path share a colour
    (solid path and filled circle: reached; dashed and hollow: missed). ``None`` where the
    runs keep no trajectories (the committed records)."""
    if any(load_trajectories(c.runs[0]) is None for v in by_task.values() for c in v if c.runs):
        return None
    tasks = list(by_task)
    n_cols = max(len(v) for v in by_task.values())
    fig = Figure(figsize=(3.4 * n_cols, 3.5 * len(tasks)))
    axes = fig.subplots(len(tasks), n_cols, squeeze=False)
    for row, task in zip(axes, tasks, strict=True):
        for ax, cell_runs in zip(row, by_task[task], strict=False):
            name = f"{algo_label(cell_runs.algo)}, {TASK_LABELS.get(task, task)}"
            if not cell_runs.runs:
                ax.set_title(f"{name}: no finished run")
                continue
            run = cell_runs.runs[0]
            ep = load_trajectories(run)
            index = np.linspace(0, len(ep["goals"]) - 1, min(n_episodes, len(ep["goals"])))
            for i in index.round().astype(int):
                length = int(ep["steps"][i]) + 1
                draw_rollout(
                    ax,
                    ep["com"][i, :length],
                    ep["goals"][i],
                    body=ep["body"][i],
                    success=bool(ep["success"][i]),
                )
            ax.set(
                aspect="equal",
                xlim=(-0.9, 0.9),
                ylim=(-0.9, 0.9),
                title=f"{name}\nseed {run.seed}: {run.metrics['success_rate']:.0%} of "
                f"{len(ep['goals'])} goals",
            )
            ax.title.set_fontsize(9)
            ax.grid(alpha=0.3)
    outcome_legend(axes[-1, 0], fontsize=8)
    return save_figure(fig, path)
