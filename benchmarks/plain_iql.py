"""Plain-PyTorch IQL of the same size as ours: the reference of ``bench_losses.py``.

Written the way a typical single-file IQL is (separate Q networks, Adam per network, a Python
loop for the Polyak update), with the same networks, batch and hyperparameters.
"""

from __future__ import annotations

import copy

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def _mlp(inp: int, out: int, hidden: int = 256) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inp, hidden),
        nn.ReLU(),
        nn.Linear(hidden, hidden),
        nn.ReLU(),
        nn.Linear(hidden, out),
    )


class PlainIQL:
    """IQL update on tensors: obs ``[B, O]``, act ``[B, A]``, rew/done ``[B, 1]``."""

    def __init__(self, obs_dim: int, act_dim: int, lr: float = 1e-4) -> None:
        self.actor = _mlp(obs_dim, 2 * act_dim)
        self.q1, self.q2 = _mlp(obs_dim + act_dim, 1), _mlp(obs_dim + act_dim, 1)
        self.q1_target, self.q2_target = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.value = _mlp(obs_dim, 1)
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr)
        self.opt_q = torch.optim.Adam([*self.q1.parameters(), *self.q2.parameters()], lr=lr)
        self.opt_v = torch.optim.Adam(self.value.parameters(), lr=lr)
        self.gamma, self.tau, self.expectile, self.beta = 0.99, 0.005, 0.7, 3.0

    def _log_prob(self, obs: Tensor, act: Tensor) -> Tensor:
        loc, scale = self.actor(obs).chunk(2, -1)
        scale = F.softplus(scale + 0.5413) + 0.1  # biased softplus, lower bound 0.1
        pre = torch.atanh(act.clamp(-1 + 1e-6, 1 - 1e-6))
        normal = torch.distributions.Normal(loc, scale)
        return (normal.log_prob(pre) - torch.log1p(-act.pow(2) + 1e-6)).sum(-1)

    def update(self, obs: Tensor, act: Tensor, rew: Tensor, next_obs: Tensor, done: Tensor):
        sa = torch.cat([obs, act], -1)
        with torch.no_grad():
            target_q = torch.min(self.q1_target(sa), self.q2_target(sa))
            next_v = self.value(next_obs)
        v = self.value(obs)
        adv = target_q - v
        loss_v = (torch.abs(self.expectile - (adv < 0).float()) * adv.pow(2)).mean()
        self.opt_v.zero_grad()
        loss_v.backward()
        self.opt_v.step()

        target = rew + self.gamma * (1 - done.float()) * next_v
        loss_q = F.mse_loss(self.q1(sa), target) + F.mse_loss(self.q2(sa), target)
        self.opt_q.zero_grad()
        loss_q.backward()
        self.opt_q.step()

        weight = torch.exp(self.beta * adv.detach()).clamp_max(100).squeeze(-1)
        loss_actor = -(weight * self._log_prob(obs, act)).mean()
        self.opt_actor.zero_grad()
        loss_actor.backward()
        self.opt_actor.step()

        with torch.no_grad():
            for net, tgt in ((self.q1, self.q1_target), (self.q2, self.q2_target)):
                for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                    tp.mul_(1 - self.tau).add_(self.tau * p)
