"""Log-likelihood of dataset actions under each policy head, from the actor's parameters.

:func:`actor_score` evaluates an actor of :func:`disa_iql.networks.make_actor` from the loss
module's parameter TensorDict without ``to_module`` / vmap / distribution objects:

* ``tanh_normal``: the math of :class:`torchrl.modules.TanhNormal` on ``[-1, 1]``
  (``tanh_loc=False``, ``safe_tanh=True``): the action is clamped to ``1 - finfo.resolution``
  before ``atanh`` and ``log pi = sum(Normal(loc, scale).log_prob(u)) - sum(2 (log 2 - u -
  softplus(-2u)))``;
* ``gaussian_tanh_mean``: ``sum_j log N(a_j; tanh(mu_j), sigma_j)``;
* ``deterministic``: ``-mean_j (a_j - tanh(mu_j))^2`` (so ``-score`` is BC's MSE and an
  advantage-weighted ``-score`` is weighted regression).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor
from torch import Tensor, nn
from torch.nn import functional as F

from disa_iql.losses.functional import FunctionalMLP
from disa_iql.networks import TanhMeanStateFreeScale, head_of

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))

#: ``(actor params, obs [..., obs_dim], action [..., A]) -> score [...]``
ScoreFn = Callable[[TensorDictBase, Tensor, Tensor], Tensor]


def tanh_normal_log_prob(loc: Tensor, scale: Tensor, action: Tensor) -> Tensor:
    """log pi(a) of TanhNormal(loc, scale) on [-1, 1]: ``[..., A]`` each -> ``[...]``."""
    lim = 1.0 - torch.finfo(action.dtype).resolution
    pre = action.clamp(-lim, lim).atanh()
    normal = -((pre - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
    log_det = 2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))
    return -log_det.sum(-1) + normal.sum(-1)


def gaussian_log_prob(loc: Tensor, log_std: Tensor, action: Tensor) -> Tensor:
    """``sum_j log N(a_j; loc_j, exp(log_std_j))``: ``[..., A]`` each (broadcast) -> ``[...]``."""
    z = (action - loc) * torch.exp(-log_std)
    return (-0.5 * z.square() - log_std - _LOG_SQRT_2PI).sum(-1)


def actor_score(actor: nn.Module) -> ScoreFn:
    """The score function of ``actor``'s head (see the module docstring)."""
    head = head_of(actor)
    net = FunctionalMLP(actor, extra=("log_std_param",))
    if head == "tanh_normal":
        (extractor,) = (m for m in actor.modules() if isinstance(m, NormalParamExtractor))

        def score(params: TensorDictBase, obs: Tensor, action: Tensor) -> Tensor:
            loc, scale = extractor(net(params, obs))
            return tanh_normal_log_prob(loc, scale, action)

        return score
    if head == "gaussian_tanh_mean":
        (module,) = (m for m in actor.modules() if isinstance(m, TanhMeanStateFreeScale))
        (key,) = (
            tuple(n.split(".")) for n, _ in actor.named_parameters() if n.endswith("log_std_param")
        )

        def score(params: TensorDictBase, obs: Tensor, action: Tensor) -> Tensor:
            return gaussian_log_prob(
                torch.tanh(net(params, obs)), module.log_std(params.get(key)), action
            )

        return score

    def score(params: TensorDictBase, obs: Tensor, action: Tensor) -> Tensor:
        return -(torch.tanh(net(params, obs)) - action).square().mean(-1)

    return score
