"""Shared synthetic batches and loss builders for the loss/penalty tests."""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict

from disa_iql.networks import NetworkConfig, make_actor, make_qvalue, make_value

OBS, ACT = 11, 5  # env paper mode: obs 11-D, action 5-D in [-1, 1]


def make_batch(batch: int = 32, seed: int = 0, obs: int = OBS, act: int = ACT) -> TensorDict:
    """A TorchRL-style transition batch with a ``visit_count`` column."""
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(batch, 1, generator=g) < 0.2
    return TensorDict(
        {
            "observation": torch.randn(batch, obs, generator=g),
            "action": torch.rand(batch, act, generator=g) * 2 - 1,
            "visit_count": torch.randint(1, 60, (batch, 1), generator=g).float(),
            "next": {
                "observation": torch.randn(batch, obs, generator=g),
                "reward": torch.randn(batch, 1, generator=g),
                "done": done,
                "terminated": done.clone(),
            },
        },
        [batch],
    )


def make_nets(
    obs: int = OBS, act: int = ACT, hidden=(32, 32), seed: int = 0, head: str = "tanh_normal"
):
    """Small actor (policy ``head``), Q and V networks (the library's builders, narrower)."""
    torch.manual_seed(seed)
    cfg = NetworkConfig(hidden_sizes=hidden, head=head)
    return make_actor(obs, act, cfg), make_qvalue(obs, act, cfg), make_value(obs, cfg)


def build(loss_cls, nets, gamma: float = 0.99, **kwargs):
    """Build ``loss_cls`` on deep copies of ``nets`` (identical weights across losses)."""
    actor, q, v = (copy.deepcopy(n) for n in nets)
    kwargs.setdefault("temperature", 3.0)
    kwargs.setdefault("expectile", 0.7)
    kwargs.setdefault("loss_function", "l2")
    torch.manual_seed(1)  # TorchRL re-initialises the extra ensemble members from the RNG
    loss = loss_cls(actor, q, v, **kwargs)
    loss.make_value_estimator(gamma=gamma)
    return loss


def losses_and_grads(loss, batch):
    """Loss terms and the gradient of their sum w.r.t. every parameter."""
    out = loss(batch.clone())
    total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
    loss.zero_grad()
    total.backward()
    grads = {k: p.grad.clone() for k, p in loss.named_parameters() if p.grad is not None}
    return out, grads
