"""TanhNormal actor evaluated without ProbabilisticActor / distribution objects.

Same math as :class:`torchrl.modules.TanhNormal` on ``[-1, 1]`` (``tanh_loc=False``,
``safe_tanh=True``): the action is clamped to ``1 - finfo.resolution`` before ``atanh`` and the
log-density is ``sum(Normal(loc, scale).log_prob(u)) - sum(2 (log 2 - u - softplus(-2u)))``.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import NormalParamExtractor
from torch import Tensor, nn
from torch.nn import functional as F
from torchrl.modules import TanhNormal

from disa_iql.losses.functional import FunctionalMLP

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def tanh_normal_log_prob(loc: Tensor, scale: Tensor, action: Tensor) -> Tensor:
    """log pi(a) of TanhNormal(loc, scale) on [-1, 1]: ``[..., A]`` each -> ``[...]``."""
    lim = 1.0 - torch.finfo(action.dtype).resolution
    pre = action.clamp(-lim, lim).atanh()
    normal = -((pre - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI
    log_det = 2.0 * (math.log(2.0) - pre - F.softplus(-2.0 * pre))
    return -log_det.sum(-1) + normal.sum(-1)


class TanhNormalActor:
    """``loc``/``scale`` of a :func:`disa_iql.networks.make_actor` actor from its parameters.

    Args:
        actor: a ProbabilisticActor whose module is ``MLP -> NormalParamExtractor`` and whose
            distribution is TanhNormal on ``[-1, 1]``.
    """

    def __init__(self, actor: nn.Module) -> None:
        head = actor.module[-1]
        kwargs = dict(head.distribution_kwargs)
        if head.distribution_class is not TanhNormal or kwargs != {"low": -1.0, "high": 1.0}:
            raise TypeError("TanhNormalActor needs a TanhNormal actor on [-1, 1]")
        (self.extractor,) = (m for m in actor.modules() if isinstance(m, NormalParamExtractor))
        self.mlp = FunctionalMLP(actor)

    def __call__(self, params: TensorDictBase, obs: Tensor) -> tuple[Tensor, Tensor]:
        """``obs`` ``[..., obs_dim]`` -> ``loc``, ``scale`` ``[..., act_dim]``."""
        return self.extractor(self.mlp(params, obs))
