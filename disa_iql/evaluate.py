"""Batched evaluation on a fixed goal set: 500 goals from seed 3407, deterministic policy."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from envs.goals import goal_half, sample_goals
from envs.rollout import EpisodeBatch, run_episodes
from envs.soft_snake import SoftSnakeEnv

EVAL_SEED = 3407
EVAL_GOALS = 500


def evaluation_goals(
    n_goals: int = EVAL_GOALS, seed: int = EVAL_SEED, goal_region: str = "full"
) -> torch.Tensor:
    """The fixed evaluation goals [n_goals, 2] (m), identical on every machine and device."""
    return sample_goals(n_goals, goal_region, generator=torch.Generator().manual_seed(seed))


@dataclass
class EvalResult:
    """Metrics of one evaluation and its episodes."""

    metrics: dict[str, float]
    episodes: EpisodeBatch


def episode_metrics(ep: EpisodeBatch, prefix: str = "") -> dict[str, float]:
    """Success rate, average return (raw rewards), average steps (failures = max), final distance."""
    return {
        f"{prefix}success_rate": ep.success.float().mean().item(),
        f"{prefix}average_return": ep.returns.double().mean().item(),
        f"{prefix}average_steps": ep.steps.double().mean().item(),
        f"{prefix}final_distance": ep.final_distance.double().mean().item(),
    }


def _select(ep: EpisodeBatch, mask: torch.Tensor) -> EpisodeBatch:
    return EpisodeBatch(*(getattr(ep, f)[mask] for f in EpisodeBatch.__dataclass_fields__))


def evaluate_policy(
    policy: Callable[[TensorDictBase], TensorDictBase],
    action_mode: str = "paper",
    n_goals: int = EVAL_GOALS,
    seed: int = EVAL_SEED,
    max_steps: int = 150,
    per_half: bool = False,
    device: torch.device | str = "cpu",
) -> EvalResult:
    """Run ``policy`` once on each evaluation goal, all in one batched env.

    With ``per_half`` the metrics are also reported for goals in the left half (x < 0,
    ``left_`` prefix) and the right half (``right_`` prefix).
    """
    env = SoftSnakeEnv(n_goals, action_mode=action_mode, max_steps=max_steps, device=device)
    ep = run_episodes(env, policy, evaluation_goals(n_goals, seed).to(device))
    metrics = episode_metrics(ep)
    if per_half:
        left = goal_half(ep.goals)
        metrics |= episode_metrics(_select(ep, left), "left_")
        metrics |= episode_metrics(_select(ep, ~left), "right_")
    return EvalResult(metrics, ep)
