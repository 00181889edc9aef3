"""A scripted steering controller: a baseline and the demo's policy (not a learned policy)."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from envs.soft_snake import SoftSnakeEnv


class ScriptedController:
    """Drive toward the goal: c = +1 if it is ahead, else back up; steer on the (2,4) pair.

    The steering command is ``gain * dtheta * c`` (clipped to [-1, 1]) where dtheta is the
    folded bearing error of the observation: a positive (2,4) bias turns the heading left
    when moving forward and right when moving backward. Callable as a TorchRL policy: reads
    ``observation`` ([B, obs_dim]), ``goal`` and ``com`` ([B, 2]), ``heading`` ([B]) and writes
    ``action``.
    """

    def __init__(self, env: SoftSnakeEnv, gain: float = 8.0) -> None:
        self.action_mode = env.action_mode
        self.gain = gain

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        delta = td.get("goal") - td.get("com")
        heading = td.get("heading")
        err = td.get("observation")[:, 2]
        ahead = torch.cos(torch.atan2(delta[:, 1], delta[:, 0]) - heading) >= 0
        direction = torch.where(ahead, 1.0, -1.0).to(err.dtype)
        steer = (self.gain * err * direction / (math.pi / 2)).clamp(-1.0, 1.0)
        zero = torch.zeros_like(steer)
        if self.action_mode == "paper":
            action = torch.stack(
                (zero, steer.clamp_min(0), zero, (-steer).clamp_min(0), direction), -1
            )
        else:
            action = torch.stack((zero, steer, direction), -1)
        td.set("action", action)
        return td
