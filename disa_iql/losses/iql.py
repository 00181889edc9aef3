"""IQL with the forward passes shared between its three terms."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from torch import Tensor
from torchrl.objectives import IQLLoss
from torchrl.objectives.utils import _vmap_func, distance_loss

from disa_iql.losses.checks import check_finite

_PARAM_NAMES = (
    "actor_network_params",
    "qvalue_network_params",
    "value_network_params",
    "target_actor_network_params",
    "target_qvalue_network_params",
    "target_value_network_params",
)


class FusedIQLLoss(IQLLoss):
    """:class:`torchrl.objectives.IQLLoss` computed in one pass.

    TorchRL's ``forward`` evaluates the target Q ensemble twice and V(s) twice (once per term).
    This subclass runs actor, target-Q ensemble, V(s), V(s') and Q ensemble once each and
    returns the same ``loss_actor``, ``loss_qvalue``, ``loss_value`` and ``entropy`` (same
    values and gradients, checked in the tests). It also rejects batches holding NaN or inf.

    Subclasses change the backup through two hooks: :meth:`_needs_next_value_grad` and
    :meth:`_value_shift` (a detached per-sample amount subtracted from V(s') in the Q target and
    from the actor's advantage).

    The constructor arguments are those of :class:`torchrl.objectives.IQLLoss`.
    """

    @property
    def _needs_next_value_grad(self) -> bool:
        """Whether :meth:`_value_shift` needs grad_{s'} V(s')."""
        return False

    def _value_shift(
        self, tensordict: TensorDictBase, next_value: Tensor, next_value_grad: Tensor | None
    ) -> Tensor | None:
        """Detached shift P, shape ``[B]`` like ``next_value``; ``None`` means no shift (IQL)."""
        return None

    def _checked_keys(self) -> list:
        return list(self.in_keys)

    def _next_state_value(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor | None]:
        """V(s') under the (detached) target value parameters, ``[B, 1]``, and optionally its
        gradient w.r.t. the next observation(s), ``[B, obs_dim]``."""
        next_td = tensordict.get("next").select(*self.value_network.in_keys, strict=False)
        with_grad = self._needs_next_value_grad
        if with_grad:
            next_td = next_td.detach().clone().requires_grad_(True)
        with (
            torch.set_grad_enabled(with_grad),
            self.target_value_network_params.to_module(
                self.value_network, preserve_module_state=False
            ),
        ):
            self.value_network(next_td)
        next_value = next_td.get(self.tensor_keys.value)
        if not with_grad:
            return next_value, None
        inputs = [next_td.get(key) for key in self.value_network.in_keys]
        grads = torch.autograd.grad(next_value.sum(), inputs)
        return next_value.detach(), torch.cat(grads, dim=-1)

    def _make_vmap(self) -> None:
        super()._make_vmap()
        self._vmap_qvalue_ensemble = _vmap_func(
            self.qvalue_network,
            (None, 0),
            randomness=self.vmap_randomness,
            pseudo_vmap=self.deactivate_vmap,
        )

    def _target_and_online_q_params(self) -> TensorDictBase:
        """Target then online Q parameters stacked along the ensemble dim, ``[2E, ...]``."""
        target, online = self.target_qvalue_network_params, self.qvalue_network_params
        if online.ndim == 0:
            target, online = target.unsqueeze(0), online.unsqueeze(0)
        return torch.cat([target, online], 0)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_finite(tensordict, self._checked_keys())
        keys = self.tensor_keys

        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            dist = self.actor_network.get_dist(tensordict)
        log_prob = dist.log_prob(tensordict.get(keys.action))

        # Target and online Q ensembles in one vmapped call: [2E, B, 1] -> target | online.
        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        q_all = self._vmap_qvalue_ensemble(td_q, self._target_and_online_q_params())
        target_q, pred_val = q_all.get(keys.state_action_value).squeeze(-1).chunk(2, dim=0)
        min_q = target_q.min(0)[0]

        td_v = tensordict.select(*self.value_network.in_keys, strict=False)
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(td_v)
        value = td_v.get(keys.value).squeeze(-1)

        next_value, next_value_grad = self._next_state_value(tensordict)
        shift = self._value_shift(tensordict, next_value.squeeze(-1), next_value_grad)
        advantage = min_q - value.detach()
        if shift is not None:
            next_value = next_value - shift.unsqueeze(-1)
            advantage = advantage - shift

        exp_a = torch.exp(advantage * self.temperature).clamp_max(100)
        loss_actor = self._reduce_loss(-(exp_a * log_prob), tensordict=tensordict)
        tensordict.set(keys.log_prob, log_prob.detach())

        loss_value = self.loss_value_diff(min_q - value, self.expectile)
        loss_value = self._reduce_loss(loss_value, tensordict=tensordict)

        target_value = self.value_estimator.value_estimate(
            tensordict, next_value=next_value
        ).squeeze(-1)
        loss_qvalue = distance_loss(
            pred_val, target_value.expand_as(pred_val), loss_function=self.loss_function
        ).sum(0)
        loss_qvalue = self._reduce_loss(loss_qvalue, tensordict=tensordict)
        td_error = (pred_val - target_value).pow(2).detach()
        tensordict.set(keys.priority, td_error.max(0).values)

        out = self._output(loss_actor, loss_qvalue, loss_value, log_prob, shift, tensordict)
        self._clear_weakrefs(tensordict, out, *_PARAM_NAMES)
        return out

    def _output(
        self,
        loss_actor: Tensor,
        loss_qvalue: Tensor,
        loss_value: Tensor,
        log_prob: Tensor,
        shift: Tensor | None,
        tensordict: TensorDictBase,
    ) -> TensorDictBase:
        """Assemble the output like TorchRL's IQLLoss (``reduction='none'`` keeps batch dims)."""
        out = {"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_value": loss_value}
        if self.reduction == "none":
            return TensorDict(out, batch_size=tensordict.batch_size)
        out["entropy"] = -log_prob.detach().mean()
        return TensorDict(out)
