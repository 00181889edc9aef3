"""TD3+BC (Fujimoto and Gu, 2021): TorchRL's ``TD3BCLoss``, its two terms computed lean."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torch.nn import functional as F
from torchrl.objectives import TD3BCLoss
from torchrl.objectives.utils import distance_loss

from disa_iql.losses.checks import check_finite
from disa_iql.losses.functional import FunctionalMLP, cat_keys, ensemble_forward
from disa_iql.networks import head_of


class FusedTD3BCLoss(TD3BCLoss):
    r""":class:`torchrl.objectives.TD3BCLoss` with its networks run from their parameters.

    The same two terms as TorchRL 0.14.1's ``qvalue_loss`` and ``actor_loss`` (values and
    gradients, checked against it in the tests), without ``to_module`` / ``vmap``: the
    actor and the Q ensemble are evaluated by
    :class:`~disa_iql.losses.functional.FunctionalMLP` (``baddbmm`` over the members), so
    the actor must be the ``deterministic`` head of :mod:`disa_iql.networks`.

    * Q loss: :math:`\sum_i \ell(Q_i(s, a), y)`, batch mean, with
      :math:`y = r + \gamma (1 - d) \min_i Q'_i(s', \mathrm{clip}(\pi'(s') + \epsilon, -1, 1))`
      and :math:`\epsilon = \mathrm{clip}(\sigma \xi, -c, c)`, :math:`\xi \sim N(0, I)`
      drawn from the global torch RNG first, as TorchRL draws it (the training app
      checkpoints that RNG, as it does for CQL's sampled actions).
    * Actor loss: :math:`-\lambda\, \mathrm{mean}\, Q_1(s, \pi(s)) + \mathrm{mean}\,
      (\pi(s) - a)^2`, :math:`\lambda = \alpha / \mathrm{mean}|Q_1(s, \pi(s))|` (detached),
      Q's parameters detached.

    The policy delay is the caller's (:class:`~disa_iql.algorithms.td3_bc.TD3BCAlgorithm`):
    the loss counts the completed updates in the buffer ``update_step`` (in ``state_dict``,
    so a checkpoint resumes the delay's phase) and :attr:`actor_step_due` says whether the
    next update is one of the actor and the target networks (every ``policy_delay``-th).

    Keyword Args:
        policy_delay: critic updates per actor and target update (the paper's 2).
        **kwargs: TD3BCLoss arguments (``action_spec``, ``alpha``, ``policy_noise``,
            ``noise_clip``, ``num_qvalue_nets``, ``loss_function``...).
    """

    def __init__(self, actor_network, qvalue_network, *, policy_delay: int = 2, **kwargs):
        if policy_delay < 1:
            raise ValueError(f"policy_delay must be >= 1, got {policy_delay}")
        super().__init__(actor_network, qvalue_network, **kwargs)
        if head_of(self.actor_network) != "deterministic":
            raise TypeError("FusedTD3BCLoss needs the deterministic actor of disa_iql.networks")
        self.policy_delay = int(policy_delay)
        self.register_buffer("update_step", torch.zeros((), dtype=torch.long))
        self._actor_fn = FunctionalMLP(self.actor_network)
        self._qvalue_fn = FunctionalMLP(self.qvalue_network)

    @property
    def actor_step_due(self) -> bool:
        """Whether the next update (number ``update_step + 1``) steps the actor and the
        targets: every ``policy_delay``-th, the paper's ``total_it % policy_freq == 0``."""
        return (int(self.update_step) + 1) % self.policy_delay == 0

    def _policy(self, params: TensorDictBase, obs: Tensor) -> Tensor:
        """The deterministic action tanh(mu(s)) ``[B, A]`` under the actor ``params``."""
        return torch.tanh(self._actor_fn(params, obs))

    def _q(self, params: TensorDictBase, obs: Tensor, action: Tensor) -> Tensor:
        """The Q ensemble of ``params`` at ``(obs, action)``: ``[E, B]``."""
        layers = self._qvalue_fn.layers(params)
        return ensemble_forward(layers, torch.cat([obs, action], -1)).squeeze(-1)

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """The Q loss and TorchRL's metadata (``td_error`` ``[E, B]``, ``next_state_value``
        ``[B]``, ``pred_value`` ``[E, B]``, ``target_value`` ``[B]``, all detached)."""
        check_finite(tensordict, self.in_keys)
        keys = self.tensor_keys
        action = tensordict.get(keys.action)
        noise = (torch.randn_like(action) * self.policy_noise).clamp(
            -self.noise_clip, self.noise_clip
        )
        obs = cat_keys(tensordict, self.actor_network.in_keys)
        next_obs = cat_keys(tensordict.get("next"), self.actor_network.in_keys)
        with torch.no_grad():
            next_action = self._policy(self.target_actor_network_params, next_obs) + noise
            next_action = next_action.clamp(self.min_action, self.max_action)
            next_q = self._q(self.target_qvalue_network_params, next_obs, next_action).min(0)[0]
            target = self.value_estimator.value_estimate(
                tensordict, next_value=next_q.unsqueeze(-1)
            ).squeeze(-1)
        pred = self._q(self.qvalue_network_params, obs, action)
        loss = distance_loss(pred, target.expand_as(pred), loss_function=self.loss_function)
        weights = self._maybe_get_priority_weight(tensordict)
        loss = self._reduce_loss(loss.sum(0), tensordict=tensordict, weights=weights)
        metadata = {
            "td_error": (pred - target).pow(2).detach(),
            "next_state_value": next_q,
            "pred_value": pred.detach(),
            "target_value": target,
        }
        return loss, metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """The actor loss and TorchRL's metadata (``state_action_value_actor`` ``[B]``,
        ``bc_loss`` and ``lmbd``, detached)."""
        check_finite(tensordict, self.in_keys)
        obs = cat_keys(tensordict, self.actor_network.in_keys)
        action = self._policy(self.actor_network_params, obs)
        first = self._qvalue_fn.layers(self.qvalue_network_params.detach())
        q = ensemble_forward([(w[:1], b[:1]) for w, b in first], torch.cat([obs, action], -1))
        q = q[0].squeeze(-1)  # Q_1 only, as the paper and TorchRL
        bc_loss = F.mse_loss(action, tensordict.get(self.tensor_keys.action))
        lmbd = self.alpha / q.abs().mean().detach()
        weights = self._maybe_get_priority_weight(tensordict)
        loss = self._reduce_loss(-lmbd * q + bc_loss, tensordict=tensordict, weights=weights)
        metadata = {"state_action_value_actor": q.detach(), "bc_loss": bc_loss.detach()}
        return loss, {**metadata, "lmbd": lmbd}
