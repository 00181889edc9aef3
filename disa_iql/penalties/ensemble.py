r"""``ensemble``: the disagreement of K critics at the batch's pairs, in value units.

The uncertainty estimator of PBRL (Bai et al., 2022) and SAC-N / EDAC (An et al., 2021):

.. math::  P(s, a) = \alpha_t \, \mathrm{std}_{k=1..K}\, Q_k(s, a),

at the pairs (s, a) of the batch, the pairs the ``count`` penalty scores. ``alpha_0`` is
PBRL's beta (dimensionless: the std is in Q's units), annealed to 0 like every DiSA-IQL
penalty (``algo.alpha_horizon``).

* **Which std.** The sample std (Bessel's ``correction=1``): the K critics are K draws of a
  critic over random initialisations; with the unbiased variance,
  :math:`E[\mathrm{std}^2]` is that spread whatever K, so a beta tuned at K = 10 means the
  same at K = 5 (the population std would shrink the penalty by :math:`\sqrt{(K-1)/K}`,
  0.89 at K = 5).
* **How the critics are trained.** Each by TD, on the whole batch, to IQL's own target
  :math:`y = r + \gamma (1 - d) V(s')` without penalty (``inputs.td_target``: V is IQL's
  value network, detached), with the squared error (``loss_ensemble``, the sum over members,
  a batch mean), by the algorithm's Adam at ``algo.lr_qvalue`` (group ``penalty``). Only the
  initialisations differ: each critic is a fresh copy of IQL's Q architecture, initialised
  by PyTorch's default from the global RNG, so their disagreement is the part of Q the data
  do not pin down, and it shrinks where (s, a) is well covered. No target copies (the
  target is V's, as for IQL's critics); the penalty does not feed back into its own target.
* **One vmapped ensemble.** The K critics' parameters are one stacked ``TensorDictParams``
  ``[K, ...]`` (``TensorDict.from_modules``, as TorchRL stacks its ensembles), evaluated in
  one call: ``torch.func.vmap`` of ``torch.func.functional_call`` over the K members, on a
  parameter-free template of the architecture (no Python loop over K modules).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictParams
from torch import Tensor, nn

from disa_iql.penalties.base import Penalty, PenaltyConfig, PenaltyInputs
from disa_iql.penalties.registry import register_penalty
from disa_iql.validation import Bound

#: the fewest critics whose std is an uncertainty estimate worth the name (issue 29)
MIN_CRITICS = 5


@dataclass
class EnsemblePenaltyConfig(PenaltyConfig):
    """``alpha_0``: beta, dimensionless (P is ``alpha_t`` critic stds, in value units);
    ``num_critics``: K, at least 5 (10: PBRL's and EDAC's ensembles)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"num_critics": Bound(MIN_CRITICS, low_open=False)}

    name: str = "ensemble"
    alpha_0: float = 1.0
    num_critics: int = 10


@register_penalty
class EnsemblePenalty(Penalty):
    """P / alpha_t = std_k Q_k(s, a) over K critics (sample std), trained by TD to IQL's
    target (module docstring). Built by :class:`~disa_iql.losses.DiSAIQLLoss`, which calls
    :meth:`build_networks` with its critic architecture."""

    Config = EnsemblePenaltyConfig
    requires_count = False
    requires_critics = True
    loss_terms = ("loss_ensemble",)

    critic_params: TensorDictParams

    def build_networks(self, make_critic: Callable[[], nn.Module]) -> None:
        """K fresh critics (each ``[..., obs_dim + A] -> [..., 1]``), their parameters stacked
        into ``critic_params`` ``[K, ...]``; the first one, moved to the meta device, is the
        template :meth:`critics` calls (kept out of the module's parameters)."""
        members = [make_critic() for _ in range(self.config.num_critics)]
        # unlocked, as TorchRL's parameter sets (seed stacking selects and swaps its leaves)
        self.critic_params = TensorDictParams(TensorDict.from_modules(*members))
        self.__dict__["_template"] = members[0].to("meta")

    def critics(self, qvalue_input: Tensor) -> Tensor:
        """Q_k(s, a) of every critic in one vmapped call: ``qvalue_input``
        ``[B, obs_dim + A]`` -> ``[K, B]``."""
        template = self.__dict__.get("_template")
        if template is None:
            raise RuntimeError(
                "the ensemble penalty has no critics: DiSAIQLLoss builds them "
                "(penalty.build_networks(make_critic)); use it through DiSAIQLLoss"
            )
        params = dict(self.critic_params.flatten_keys(".").items())

        def member(weights: dict[str, Tensor], x: Tensor) -> Tensor:
            return torch.func.functional_call(template, weights, (x,))

        return torch.func.vmap(member, in_dims=(0, None))(params, qvalue_input).squeeze(-1)

    def terms(self, inputs: PenaltyInputs) -> tuple[Tensor, dict[str, Tensor]]:
        """``std_k Q_k(s, a)`` ``[B]`` and ``{"loss_ensemble": sum_k (Q_k - y)^2 [B],
        "ensemble_std": the same std [B]}`` (logged as its batch mean)."""
        if inputs.qvalue_input is None or inputs.td_target is None:
            raise ValueError("the ensemble penalty needs inputs.qvalue_input and td_target")
        q = self.critics(inputs.qvalue_input)
        std = q.detach().std(0, correction=1)
        loss = (q - inputs.td_target.detach()).square().sum(0)
        return std, {"loss_ensemble": loss, "ensemble_std": std}

    def forward(self, inputs: PenaltyInputs) -> Tensor:
        return self.terms(inputs)[0]
