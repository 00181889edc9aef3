"""Run one episode in each of B batched envs with a policy and collect what evaluation needs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase

from envs.soft_snake import SoftSnakeEnv


@dataclass
class EpisodeBatch:
    """Results of B episodes (one per env), on the CPU.

    Attributes:
        goals: [B, 2] m. com: COM trajectories [B, T + 1, 2] m, frozen after each episode ends.
        success: [B] bool. steps: [B] int64, RL steps until done (max_steps on failure).
        returns: [B] undiscounted sum of raw env rewards. final_distance: [B] m.
        body: final body shape [B, N, 2] m.
    """

    goals: torch.Tensor
    com: torch.Tensor
    success: torch.Tensor
    steps: torch.Tensor
    returns: torch.Tensor
    final_distance: torch.Tensor
    body: torch.Tensor


@torch.no_grad()
def run_episodes(
    env: SoftSnakeEnv,
    policy: Callable[[TensorDictBase], TensorDictBase],
    goals: torch.Tensor | None = None,
    max_steps: int | None = None,
) -> EpisodeBatch:
    """Reset every env (to ``goals`` [B, 2] if given) and run until all are done.

    Envs keep being stepped after their episode ends (the batch moves together), but
    their rewards, steps and trajectory stop counting at the first ``done``.
    """
    max_steps = env.max_steps if max_steps is None else max_steps
    reset_td = None if goals is None else TensorDict({"goal": goals}, batch_size=env.batch_size)
    td = env.reset(reset_td)
    n = env.n_envs
    done = torch.zeros(n, dtype=torch.bool, device=env.device)
    success = torch.zeros_like(done)
    steps = torch.zeros(n, dtype=torch.int64, device=env.device)
    returns = torch.zeros(n, dtype=env.float_dtype, device=env.device)
    com = [td.get("com").clone()]
    body = env.body_points()
    for _ in range(max_steps):
        td = env.step(policy(td)).get("next")
        live = ~done
        returns += td.get("reward")[:, 0] * live
        steps += live
        com.append(torch.where(live[:, None], td.get("com"), com[-1]))
        body = torch.where(live[:, None, None], env.body_points(), body)
        success |= live & td.get("success")[:, 0]
        done |= td.get("done")[:, 0]
        if bool(done.all()):
            break
    goal = td.get("goal")
    final = com[-1]
    return EpisodeBatch(
        goals=goal.cpu(),
        com=torch.stack(com, 1).cpu(),
        success=success.cpu(),
        steps=steps.cpu(),
        returns=returns.cpu(),
        final_distance=(goal - final).norm(dim=-1).cpu(),
        body=body.cpu(),
    )
