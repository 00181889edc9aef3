"""Back-stepping experience replay (BER, Qi et al. RA-L 2024): reversed transitions.

The soft snake is approximately reversible: replaying a step with the wave direction
reversed (c -> -c) and the bias ramp run backwards takes the body close to where the step
started. From a forward episode s_0 .. s_T (paper action mode) BER builds the reversed
episode s_T .. s_0 whose goal is relabelled to the start point X_0, so that it reaches its
target. Forward step k (s_k -> s_{k+1}, biases ramping b_{k-1} -> b_k, direction c_k) gives
the back-stepping transition s_{k+1} -> s_k with action (b_{k-1}, -c_k):

    observation      = [X_0 - X_{k+1}, dtheta(s_{k+1}), b_k, b_{k+1}]
    next/observation = [X_0 - X_k,     dtheta(s_k),     b_{k-1}, b_k]

(b_{-1} = 0; at the reversed start s_T the "previous" biases are b_{T-1}). Rewards and
success are recomputed with the env's reward function, with d0 = |X_0 - X_T|.

Each reversed step is also simulated from s_{k+1} (velocities negated) to measure the
reversal error; transitions with ``|pose_b - pose_k| > K |pose_{k+1} - pose_k|`` are dropped,
pose = (x, y, L/2 * heading) in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict

from envs.physics import Actuation, SnakeDynamics, SnakeState
from envs.soft_snake import bearing_error, goal_reward


@dataclass
class ForwardEpisode:
    """One recorded forward episode of T steps in paper action mode (tensors on one device).

    Attributes:
        com: COM [T + 1, 2] m (index 0 = reset). heading: [T + 1] rad.
        com_vel: [T + 1, 2] m/s. heading_rate: [T + 1] rad/s.
        bias: bias actions b_k in [0, 1], [T, 4]. direction: wave direction c_k = +-1, [T].
    """

    com: torch.Tensor
    heading: torch.Tensor
    com_vel: torch.Tensor
    heading_rate: torch.Tensor
    bias: torch.Tensor
    direction: torch.Tensor

    @property
    def n_steps(self) -> int:
        return self.bias.shape[0]


def _pose(com: torch.Tensor, heading: torch.Tensor, half_length: float) -> torch.Tensor:
    return torch.cat((com, half_length * heading[:, None]), -1)


def reversal_error(
    ep: ForwardEpisode, dynamics: SnakeDynamics
) -> tuple[torch.Tensor, torch.Tensor]:
    """Simulate every reversed step; return (|pose_b - pose_k|, |pose_{k+1} - pose_k|), [T] m."""
    p = dynamics.p
    ell = p.bias_gain
    start = SnakeState(ep.com[1:], ep.heading[1:], -ep.com_vel[1:], -ep.heading_rate[1:])
    bias_prev = torch.cat((torch.zeros_like(ep.bias[:1]), ep.bias[:-1]))
    act = Actuation(bias=ell * bias_prev, bias_prev=ell * ep.bias, direction=-ep.direction)
    far = ep.com[1:] + 1e3
    active = torch.ones(ep.n_steps, dtype=torch.bool, device=ep.com.device)
    back, _, _, _ = dynamics.step(start, act, far, active)
    half = p.length / 2
    pose_k = _pose(ep.com[:-1], ep.heading[:-1], half)
    error = (_pose(back.com, back.heading, half) - pose_k).norm(dim=-1)
    step = (_pose(ep.com[1:], ep.heading[1:], half) - pose_k).norm(dim=-1)
    return error, step


def backstep_transitions(
    ep: ForwardEpisode,
    dynamics: SnakeDynamics,
    k_filter: float = 0.5,
    min_start_distance: float = 0.1,
) -> tuple[TensorDict, torch.Tensor]:
    """Back-stepping transitions of one episode, already filtered.

    Returns:
        a TensorDict [M] in the env's conventions (``observation``, ``action`` in env units,
        ``next``: ``observation``, ``reward`` [M,1], ``done``/``terminated``/``truncated``
        [M,1], ``success`` [M,1]) with M <= T, and the reversal error ratio of all T steps.
        Episodes that end within ``min_start_distance`` (m) of their start give M = 0.
    """
    if not 0.0 < k_filter < 1.0:
        raise ValueError(f"k_filter must be in (0, 1), got {k_filter}")
    tol = dynamics.p.goal_tolerance
    target = ep.com[0]
    zeros = torch.zeros_like(ep.bias[:1])
    b = ep.bias
    b_prev = torch.cat((zeros, b[:-1]))
    b_next = torch.cat((b[1:], b[-1:]))
    delta_start, delta_end = target - ep.com[1:], target - ep.com[:-1]
    err_start = bearing_error(delta_start, ep.heading[1:])
    err_end = bearing_error(delta_end, ep.heading[:-1])
    dist_end = delta_end.norm(dim=-1)
    dist0 = (target - ep.com[-1]).norm().expand_as(dist_end)
    success = dist_end <= tol
    reward = goal_reward(dist_end, dist0, err_end, success)
    observation = torch.cat((delta_start, err_start[:, None], b, b_next), -1)
    next_obs = torch.cat((delta_end, err_end[:, None], b_prev, b), -1)
    action = torch.cat((b_prev, -ep.direction[:, None]), -1)
    error, step = reversal_error(ep, dynamics)
    ratio = error / step.clamp_min(1e-12)
    keep = ratio <= k_filter
    if dist0[0] < min_start_distance:
        keep = torch.zeros_like(keep)
    flag = success[:, None]
    td = TensorDict(
        {
            "observation": observation,
            "action": action,
            "next": {
                "observation": next_obs,
                "reward": reward[:, None],
                "done": flag,
                "terminated": flag,
                "truncated": torch.zeros_like(flag),
                "success": flag,
            },
        },
        batch_size=[ep.n_steps],
    )
    return td[keep], ratio
