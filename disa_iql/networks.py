"""Network builders shared by every algorithm: actor (one of three policy heads), Q and V MLPs.

All networks read the TorchRL keys ``observation`` (``[B, obs_dim]``) and ``action``
(``[B, act_dim]``, in ``[-1, 1]``) and write ``loc``/``scale``/``action``, ``state_action_value``
(``[B, 1]``) or ``state_value`` (``[B, 1]``).

Policy heads (``NetworkConfig.head``, the ``algo.policy_head`` config key); every actor writes
``action`` in ``[-1, 1]``, in ``ExplorationType.DETERMINISTIC`` for the probabilistic heads,
which is how every evaluation runs:

======================  ===================================================  =================
head                    distribution at a state s                            evaluation action
======================  ===================================================  =================
``tanh_normal``         TanhNormal(loc(s), scale(s)), scale >= ``scale_lb``  tanh(loc)
``gaussian_tanh_mean``  Normal(tanh(mu(s)), sigma), sigma state-independent  tanh(mu)
``deterministic``       none: the point tanh(mu(s)), fitted by MSE           tanh(mu)
======================  ===================================================  =================

``gaussian_tanh_mean`` is d3rlpy's IQL/AWAC policy (and the DiSA-IQL authors'): one log-std
per action dimension, squashed into ``[LOG_STD_MIN, LOG_STD_MAX]`` by a sigmoid (it starts at
-1.5); its mean is the evaluation action, and a dataset action at the box bound costs no
``atanh``. ``tanh_normal`` fits ``atanh`` of the dataset actions, so actions at the bound
(clipped to +-(1 - 1e-5): atanh about 6.1) dominate its pre-tanh Gaussian, and tanh(loc) is
not the mean action.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.modules import (
    MLP,
    Actor,
    IndependentNormal,
    NormalParamExtractor,
    ProbabilisticActor,
    TanhNormal,
    ValueOperator,
)

OBS_KEY = "observation"
ACTION_KEY = "action"
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  # d3rlpy's IQL policy
POLICY_HEADS = ("tanh_normal", "gaussian_tanh_mean", "deterministic")
#: heads with a density (required where a loss samples actions, e.g. CQL)
PROBABILISTIC_HEADS = ("tanh_normal", "gaussian_tanh_mean")


@dataclass
class NetworkConfig:
    """Sizes of the MLPs (hidden layer widths, ReLU activations) and the actor's head."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    scale_lb: float = 0.1  # tanh_normal only
    head: str = "tanh_normal"

    @classmethod
    def of_algo(cls, cfg: Any) -> NetworkConfig:
        """Sizes and head of an algo config (an :class:`~disa_iql.algorithms.AlgoConfig`:
        ``hidden_sizes``, ``policy_head`` a ``PolicyHead``; checkpoints from before the heads
        are read with ``tanh_normal``, :func:`~disa_iql.train.checkpoint.upgrade_state`)."""
        return cls(hidden_sizes=tuple(cfg.hidden_sizes), head=cfg.policy_head.name)


class TanhMeanStateFreeScale(nn.Module):
    """``x [..., A] -> (tanh(x), sigma)``, sigma ``[..., A]`` one learned value per dimension:
    ``exp(LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) sigmoid(log_std_param))``."""

    def __init__(self, act_dim: int) -> None:
        super().__init__()
        self.log_std_param = nn.Parameter(torch.zeros(act_dim))

    def log_std(self, param: Tensor | None = None) -> Tensor:
        """The squashed log-std ``[A]`` (of ``param`` when given: functional evaluation)."""
        param = self.log_std_param if param is None else param
        return LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) * torch.sigmoid(param)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        loc = torch.tanh(x)
        return loc, self.log_std().exp().expand_as(loc)


def check_head(name: str) -> str:
    """``name`` if it is a policy head, else a ``ValueError`` listing the valid ones."""
    if name not in POLICY_HEADS:
        raise ValueError(f"unknown policy head {name!r}; valid: {', '.join(POLICY_HEADS)}")
    return name


def head_of(actor: nn.Module) -> str:
    """The head of an actor built by :func:`make_actor` (``TypeError`` for other modules)."""
    kinds = {
        NormalParamExtractor: "tanh_normal",
        TanhMeanStateFreeScale: "gaussian_tanh_mean",
        nn.Tanh: "deterministic",
    }
    for module in actor.modules():
        for kind, name in kinds.items():
            if isinstance(module, kind):
                return name
    raise TypeError(f"{type(actor).__name__} is not an actor built by disa_iql.networks")


def action_spec(act_dim: int) -> Bounded:
    """The normalised action box ``[-1, 1]^act_dim``."""
    return Bounded(-torch.ones(act_dim), torch.ones(act_dim), (act_dim,))


def _keep_input_dtype(module: nn.Module, args: tuple, output: Tensor) -> Tensor:
    """Forward hook: an MLP's output in its input's dtype, so under bf16 autocast only the
    matmuls inside run in bf16 and every head, loss and target sees float32 (a no-op
    otherwise)."""
    return output.to(args[0].dtype)


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int]) -> MLP:
    mlp = MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden_sizes),
        activation_class=nn.ReLU,
    )
    mlp.register_forward_hook(_keep_input_dtype)
    return mlp


def make_actor(obs_dim: int, act_dim: int, cfg: NetworkConfig | None = None) -> TensorDictModule:
    """The actor of ``cfg.head`` on ``[-1, 1]^act_dim`` (see the module docstring)."""
    cfg = cfg or NetworkConfig()
    head, spec = check_head(cfg.head), action_spec(act_dim)
    if head == "deterministic":
        net = nn.Sequential(_mlp(obs_dim, act_dim, cfg.hidden_sizes), nn.Tanh())
        return Actor(net, in_keys=[OBS_KEY], out_keys=[ACTION_KEY], spec=spec)
    if head == "tanh_normal":
        params = NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=cfg.scale_lb)
        net = nn.Sequential(_mlp(obs_dim, 2 * act_dim, cfg.hidden_sizes), params)
        dist = {"distribution_class": TanhNormal, "distribution_kwargs": {"low": -1.0, "high": 1.0}}
    else:
        net = nn.Sequential(
            _mlp(obs_dim, act_dim, cfg.hidden_sizes), TanhMeanStateFreeScale(act_dim)
        )
        dist = {"distribution_class": IndependentNormal}
    module = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[ACTION_KEY],
        spec=spec,
        return_log_prob=False,
        **dist,
    )


def make_qvalue(obs_dim: int, act_dim: int, cfg: NetworkConfig | None = None) -> ValueOperator:
    """Q(s, a) MLP on ``cat([observation, action])``, writes ``state_action_value`` [B, 1]."""
    cfg = cfg or NetworkConfig()
    net = _mlp(obs_dim + act_dim, 1, cfg.hidden_sizes)
    return ValueOperator(net, in_keys=[OBS_KEY, ACTION_KEY], out_keys=["state_action_value"])


def make_value(obs_dim: int, cfg: NetworkConfig | None = None) -> ValueOperator:
    """V(s) MLP, writes ``state_value`` [B, 1]."""
    cfg = cfg or NetworkConfig()
    net = _mlp(obs_dim, 1, cfg.hidden_sizes)
    return ValueOperator(net, in_keys=[OBS_KEY], out_keys=["state_value"])
