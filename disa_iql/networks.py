"""Network builders shared by every algorithm: actor, Q-value and state-value MLPs.

All networks read the TorchRL keys ``observation`` (``[B, obs_dim]``) and ``action``
(``[B, act_dim]``, in ``[-1, 1]``) and write ``loc``/``scale``/``action``, ``state_action_value``
(``[B, 1]``) or ``state_value`` (``[B, 1]``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

OBS_KEY = "observation"
ACTION_KEY = "action"


@dataclass
class NetworkConfig:
    """Sizes of the MLPs (hidden layer widths, ReLU activations)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    scale_lb: float = 0.1


def action_spec(act_dim: int) -> Bounded:
    """The normalised action box ``[-1, 1]^act_dim``."""
    return Bounded(-torch.ones(act_dim), torch.ones(act_dim), (act_dim,))


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int]) -> MLP:
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden_sizes),
        activation_class=nn.ReLU,
    )


def make_actor(obs_dim: int, act_dim: int, cfg: NetworkConfig | None = None) -> ProbabilisticActor:
    """TanhNormal actor on [-1, 1]; scale ``biased_softplus_1.0`` floored at ``cfg.scale_lb``."""
    cfg = cfg or NetworkConfig()
    net = nn.Sequential(
        _mlp(obs_dim, 2 * act_dim, cfg.hidden_sizes),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=cfg.scale_lb),
    )
    module = TensorDictModule(net, in_keys=[OBS_KEY], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[ACTION_KEY],
        spec=action_spec(act_dim),
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=False,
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
