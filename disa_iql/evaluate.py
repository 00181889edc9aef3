"""Batched evaluation on a fixed goal set: 500 goals from seed 3407, deterministic policy.

The CLI on a training checkpoint is :mod:`disa_iql.train.evaluate` (``disa-evaluate``).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase

from disa_iql.runinfo import write_json
from envs.factory import make_env
from envs.goals import RADIUS_RANGE, goal_sector, in_goal_region, sample_goals
from envs.render import save_rollouts_png
from envs.rollout import EpisodeBatch, run_episodes

EVAL_SEED = 3407
EVAL_GOALS = 500


def evaluation_goals(
    n_goals: int = EVAL_GOALS,
    seed: int = EVAL_SEED,
    goal_region: str = "full",
    radius_range: tuple[float, float] = RADIUS_RANGE,
) -> torch.Tensor:
    """The fixed evaluation goals [n_goals, 2] (m), identical on every machine and device."""
    generator = torch.Generator().manual_seed(seed)
    return sample_goals(n_goals, goal_region, tuple(radius_range), generator=generator)


@dataclass
class EvalResult:
    """Metrics of one evaluation and its episodes."""

    metrics: dict[str, float]
    episodes: EpisodeBatch


def episode_metrics(ep: EpisodeBatch, prefix: str = "") -> dict[str, float]:
    """Success rate, average return (raw rewards), average steps (failures = max), final
    distance (m), each averaged over the episodes."""
    return {
        f"{prefix}success_rate": ep.success.float().mean().item(),
        f"{prefix}average_return": ep.returns.double().mean().item(),
        f"{prefix}average_steps": ep.steps.double().mean().item(),
        f"{prefix}final_distance": ep.final_distance.double().mean().item(),
    }


def summary_line(metrics: dict[str, float]) -> str:
    """The headline of an evaluation in one short line: success (%), with the seen and unseen
    goals' where there are both, average return and average steps."""
    line = f"success {100 * metrics['success_rate']:.1f} %"
    if "seen_success_rate" in metrics and "unseen_success_rate" in metrics:
        seen, unseen = metrics["seen_success_rate"], metrics["unseen_success_rate"]
        line += f" (seen {100 * seen:.1f}, unseen {100 * unseen:.1f})"
    return f"{line}, return {metrics['average_return']:.1f}, steps {metrics['average_steps']:.0f}"


def _select(ep: EpisodeBatch, mask: torch.Tensor) -> EpisodeBatch:
    return EpisodeBatch(*(getattr(ep, f)[mask] for f in EpisodeBatch.__dataclass_fields__))


def evaluate_policy(
    policy: Callable[[TensorDictBase], TensorDictBase],
    action_mode: str = "paper",
    n_goals: int = EVAL_GOALS,
    seed: int = EVAL_SEED,
    max_steps: int = 150,
    device: torch.device | str = "cpu",
    goal_region: str = "full",
    radius_range: tuple[float, float] = RADIUS_RANGE,
    per_sector: bool = False,
    seen: tuple[str, tuple[float, float]] | None = None,
) -> EvalResult:
    """Run ``policy`` once on each evaluation goal, all in one batched env.

    The goals are the first ``n_goals`` of the fixed set of ``goal_region`` and
    ``radius_range`` (m). With ``per_sector`` the metrics are also reported for each 90 degree
    sector (``sector<k>_`` prefix, :func:`envs.goals.goal_sector`; sector 1 is the ``quarter``
    region). With ``seen``, a
    dataset's ``(goal_region, radius_range)``, also for the goals inside it (``seen_``) and
    outside it (``unseen_``), each where there is one.

    The caller's torch RNG states are left untouched (``fork_rng``), so evaluating during
    training never changes the training trajectory.
    """
    device = torch.device(device)
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        env = make_env(
            {"action_mode": action_mode}, n_goals, max_steps=max_steps, device=device, seed=seed
        )
        goals = evaluation_goals(n_goals, seed, goal_region, radius_range).to(device)
        ep = run_episodes(env, policy, goals)
    metrics = episode_metrics(ep)
    if per_sector:
        sector = goal_sector(ep.goals)
        for k in range(4):
            if bool((sector == k).any()):
                metrics |= episode_metrics(_select(ep, sector == k), f"sector{k}_")
    if seen is not None:
        inside = in_goal_region(ep.goals, seen[0], tuple(seen[1]))
        for prefix, mask in (("seen_", inside), ("unseen_", ~inside)):
            if bool(mask.any()):
                metrics |= episode_metrics(_select(ep, mask), prefix)
    return EvalResult(metrics, ep)


def plot_trajectories(
    path: str | Path, ep: EpisodeBatch, n_plot: int = 24, title: str = ""
) -> Path:
    """Figure of ``n_plot`` episodes spread over the goal set: body, COM path and goal with its
    0.03 m success circle, in one colour per episode (solid and filled: reached; dashed and
    hollow: missed)."""
    index = np.linspace(0, len(ep.goals) - 1, min(n_plot, len(ep.goals))).round().astype(int)
    return save_rollouts_png(
        path,
        [ep.com[i].numpy() for i in index],
        ep.goals[index].numpy(),
        bodies=[ep.body[i].numpy() for i in index],
        successes=ep.success[index].tolist(),
        title=title,
    )


def save_evaluation(
    result: EvalResult, out_dir: str | Path, title: str = "", figure: bool = True
) -> dict[str, Path]:
    """Write ``metrics.json``, ``trajectories.npz`` (every episode) and, with ``figure``,
    ``trajectories.png``, all into a temporary directory in ``out_dir`` first and then renamed
    into place: a failed write (a full disk) leaves none of them half written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"metrics": "metrics.json", "trajectories": "trajectories.npz"}
    if figure:
        files["figure"] = "trajectories.png"
    tmp = Path(tempfile.mkdtemp(prefix=".eval-", dir=out_dir))
    try:
        arrays = {k: v.numpy() for k, v in asdict(result.episodes).items()}
        np.savez_compressed(tmp / files["trajectories"], **arrays)
        write_json(tmp / files["metrics"], result.metrics)
        if figure:
            plot_trajectories(tmp / files["figure"], result.episodes, title=title)
        for name in files.values():
            os.replace(tmp / name, out_dir / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {key: out_dir / name for key, name in files.items()}
