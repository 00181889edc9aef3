"""Dataset statistics (docs/design.md section 4.4) and the action map to [-1, 1].

``NormStats`` lives in ``metadata.json["normalization"]``: action bounds, reward range,
observation mean / std. ``episode_returns``: each episode's undiscounted return (the
``summary`` of ``metadata.json`` and ``preprocess.reward=return_range``). ``ActionNormalize``
maps replay-buffer actions to [-1, 1]; the reward, time-limit and observation choices are in
:mod:`disa_iql.data.preprocess`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from disa_iql.data.layout import NestedKey
from envs.action_scaling import action_to_unit, unit_to_action

#: actions are clipped to +-ACTION_CLIP after normalisation (TanhNormal log-prob is finite)
ACTION_CLIP = 1.0 - 1e-5


def normalize_action(
    action: torch.Tensor, low: torch.Tensor, high: torch.Tensor, clip: float = ACTION_CLIP
) -> torch.Tensor:
    """Env units -> [-clip, clip]: ``2 (a - low) / (high - low) - 1``, [..., act_dim]."""
    return action_to_unit(action, low, high).clamp(-clip, clip)


def denormalize_action(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """[-1, 1] -> env units (inverse of ``normalize_action`` without the clip), [..., act_dim]."""
    return unit_to_action(action.clamp(-1.0, 1.0), low, high)


def normalize_reward(reward: torch.Tensor, r_min: float, r_max: float) -> torch.Tensor:
    """Raw env reward -> [-1, 1] by min-max scaling with the dataset's reward range."""
    return 2.0 * (reward - r_min) / max(r_max - r_min, 1e-12) - 1.0


def episode_returns(data: TensorDictBase) -> torch.Tensor:
    """The undiscounted return of each episode of ``data``, [K] float64 on the CPU.

    Episodes are the runs of rows that end at ``next/done`` (TorchRL convention; terminal or
    time-out), as IQL's ``split_into_trajectories`` splits D4RL data; rows after the last
    ``done``, if any, are one more (unfinished) episode. In an opened dataset these are the
    ``episode`` ids 0..K-1 (``check_contents``). Summed in row order on the CPU, so every call
    on the same rows gives the same bits, whatever device the data is on.
    """
    done = data.get(("next", "done"))[:, 0].cpu().long()
    reward = data.get(("next", "reward"))[:, 0].cpu().to(torch.float64)
    segment = done.cumsum(0) - done  # the episode of each row: the dones before it
    n_episodes = int(segment[-1]) + 1 if len(segment) else 0
    return torch.zeros(n_episodes, dtype=torch.float64).index_add_(0, segment, reward)


@dataclass(frozen=True)
class NormStats:
    """Dataset statistics: action bounds (env spec), reward range, observation mean / std."""

    action_low: list[float]
    action_high: list[float]
    reward_min: float
    reward_max: float
    obs_mean: list[float]
    obs_std: list[float]

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> NormStats:
        return cls(**{k: d[k] for k in cls.__dataclass_fields__})

    @classmethod
    def compute(
        cls,
        obs: torch.Tensor,
        reward: torch.Tensor,
        action_low: torch.Tensor,
        action_high: torch.Tensor,
        chunk: int = 1 << 20,
    ) -> NormStats:
        """Statistics of ``obs`` [N, obs_dim] and ``reward`` [N, 1], streamed in row chunks."""
        total = torch.zeros(obs.shape[-1], dtype=torch.float64)
        total_sq = torch.zeros_like(total)
        for start in range(0, obs.shape[0], chunk):
            part = obs[start : start + chunk].to(torch.float64)
            total += part.sum(0)
            total_sq += part.square().sum(0)
        n = max(obs.shape[0], 1)
        mean = total / n
        std = (total_sq / n - mean.square()).clamp_min(0.0).sqrt()
        return cls(
            action_low=action_low.tolist(),
            action_high=action_high.tolist(),
            reward_min=float(reward.min()),
            reward_max=float(reward.max()),
            obs_mean=mean.tolist(),
            obs_std=std.tolist(),
        )


class ActionNormalize(Transform):
    """Replay-buffer transform: ``action`` from env units to [-1+1e-5, 1-1e-5].

    Rewards, time limits and observations are the business of
    :func:`disa_iql.data.preprocess.preprocess_transform`, which starts with this transform;
    the stored data is untouched (samples are copies).
    """

    def __init__(self, stats: NormStats, action_key: NestedKey | str = "action") -> None:
        super().__init__(in_keys=[action_key], out_keys=[action_key])
        self.stats = stats
        self.register_buffer("action_low", torch.tensor(stats.action_low))
        self.register_buffer("action_high", torch.tensor(stats.action_high))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        (action_key,) = self.in_keys
        action = tensordict.get(action_key)
        low, high = self.action_low.to(action), self.action_high.to(action)
        tensordict.set(action_key, normalize_action(action, low, high))
        return tensordict

    _call = forward
