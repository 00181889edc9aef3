"""Env-facing policies: an actor acting in [-1, 1]^A wrapped to write env-unit actions."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from envs.action_scaling import unit_to_action


class UnitActionPolicy:
    """Wrap an actor acting in [-1, 1]^A into a policy writing ``action`` in env units.

    ``deterministic`` uses the head's deterministic action (e.g. tanh of the mean);
    ``observation_transform`` (e.g. a TorchRL ``ObservationNorm``) maps the env's
    ``observation`` [B, obs_dim] to what the actor was trained on; ``low``/``high`` [act_dim]
    are the env's action box.
    """

    def __init__(
        self,
        actor: nn.Module,
        low: torch.Tensor,
        high: torch.Tensor,
        deterministic: bool = True,
        observation_transform: nn.Module | None = None,
    ) -> None:
        self.actor, self.low, self.high = actor, low, high
        self.observation_transform = observation_transform
        self.exploration = (
            ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        )

    @torch.no_grad()
    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        obs = td.select("observation")
        if self.observation_transform is not None:
            obs = self.observation_transform(obs)
        with set_exploration_type(self.exploration):
            unit = self.actor(obs).get("action")
        td.set("action", unit_to_action(unit, self.low, self.high))
        return td
