"""IQL with the forward passes shared between its three terms."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from torch import Tensor
from torchrl.objectives import IQLLoss
from torchrl.objectives.utils import distance_loss

from disa_iql.losses.actor_score import actor_score
from disa_iql.losses.checks import check_finite
from disa_iql.losses.functional import FunctionalMLP, cat_keys, ensemble_forward
from disa_iql.networks import PROBABILISTIC_HEADS, head_of

_PARAM_NAMES = (
    "actor_network_params",
    "qvalue_network_params",
    "value_network_params",
    "target_actor_network_params",
    "target_qvalue_network_params",
    "target_value_network_params",
)


def weight_diagnostics(weight: Tensor, value: Tensor) -> dict[str, Tensor]:
    """Logged (never optimised) scalars of the actor's advantage weights ``[B]`` and V(s)
    ``[B]``: ``weight_ess``, the effective sample size ``(sum w)^2 / (B sum w^2)`` as a
    fraction of the batch (1: plain BC, 1/B: one sample carries the update);
    ``weight_clipped``, the fraction of weights at the clip (100); ``value_mean``."""
    ess = weight.sum().square() / (weight.numel() * weight.square().sum())
    return {
        "weight_ess": ess,
        "weight_clipped": (weight >= 100).float().mean(),
        "value_mean": value.mean(),
    }


class FusedIQLLoss(IQLLoss):
    """:class:`torchrl.objectives.IQLLoss` computed in one pass.

    TorchRL's ``forward`` evaluates the target Q ensemble twice and V(s) twice (once per term).
    This subclass runs actor, target-Q ensemble, V(s), V(s') and Q ensemble once each and
    returns the same ``loss_actor``, ``loss_qvalue``, ``loss_value`` and ``entropy`` (bitwise
    the same values and gradients, checked in the tests). It also rejects batches holding NaN
    or inf.

    The networks are evaluated from TorchRL's parameter TensorDicts without ``to_module``/vmap
    (:class:`~disa_iql.losses.functional.FunctionalMLP`, ``baddbmm`` over ensemble members) and
    the actor's log-likelihood of the dataset actions comes from its parameters directly
    (:func:`~disa_iql.losses.actor_score.actor_score`, any head of :mod:`disa_iql.networks`:
    with the ``deterministic`` head the actor loss is advantage-weighted MSE and no
    ``entropy`` is reported), so the actor, Q and V networks must be the Linear/ReLU MLPs of
    :mod:`disa_iql.networks`.

    Two switches reproduce the authors' DiSA-IQL critic (docs/design.md section 8.1), both off
    by default: ``q_estimate="mean_online"`` feeds the mean of the online Q ensemble
    (detached) to the V loss and the actor's advantage instead of the min of the target
    ensemble (TorchRL's), and ``qvalue_fit="ensemble_mean"`` regresses the ensemble mean on
    the target instead of each member (the loss is then one squared error per sample, not a
    sum over members).

    Subclasses change the backup through two hooks: :meth:`_needs_next_value_grad` and
    :meth:`_value_shift` (a detached per-sample amount subtracted from V(s') in the Q target and
    from the actor's advantage, and extra per-sample terms of the output).

    The constructor arguments are those of :class:`torchrl.objectives.IQLLoss`, plus the
    keyword-only ``q_estimate`` (``min_target`` | ``mean_online``) and ``qvalue_fit``
    (``per_member`` | ``ensemble_mean``).
    """

    Q_ESTIMATES = ("min_target", "mean_online")
    QVALUE_FITS = ("per_member", "ensemble_mean")

    def __init__(
        self, *args, q_estimate: str = "min_target", qvalue_fit: str = "per_member", **kwargs
    ) -> None:
        for name, value, valid in (
            ("q_estimate", q_estimate, self.Q_ESTIMATES),
            ("qvalue_fit", qvalue_fit, self.QVALUE_FITS),
        ):
            if value not in valid:
                raise ValueError(f"{name}={value!r}; valid: {', '.join(valid)}")
        super().__init__(*args, **kwargs)
        self.q_estimate = q_estimate
        self.qvalue_fit = qvalue_fit

    @property
    def _needs_next_value_grad(self) -> bool:
        """Whether :meth:`_value_shift` needs grad_{s'} V(s')."""
        return False

    def _value_shift(
        self, tensordict: TensorDictBase, next_value: Tensor, next_value_grad: Tensor | None
    ) -> tuple[Tensor | None, dict[str, Tensor]]:
        """Detached shift P, shape ``[B]`` like ``next_value`` (``None``: no shift, IQL), and
        extra per-sample terms ``{key: [B]}`` of the output: ``loss_*`` ones reduced like the
        losses (and optimised with them), the others averaged (logged)."""
        return None, {}

    def _checked_keys(self) -> list:
        return list(self.in_keys)

    def _make_vmap(self) -> None:
        super()._make_vmap()  # TorchRL's vmapped calls, still used by IQLLoss's own methods
        self._actor_score = actor_score(self.actor_network)
        self._probabilistic = head_of(self.actor_network) in PROBABILISTIC_HEADS
        self._qvalue_fn = FunctionalMLP(self.qvalue_network)
        self._value_fn = FunctionalMLP(self.value_network)

    def _q_estimate(self, q_input: Tensor, online_q: Tensor) -> Tensor:
        """The detached Q(s, a) ``[B]`` of the V loss and the advantage: the min of the
        target ensemble, or the mean of ``online_q`` ``[E, B]`` (``q_estimate``)."""
        if self.q_estimate == "mean_online":
            return online_q.detach().mean(0)
        with torch.no_grad():
            target_layers = self._qvalue_fn.layers(self.target_qvalue_network_params)
            return ensemble_forward(target_layers, q_input).squeeze(-1).min(0)[0]

    def _next_state_value(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor | None]:
        """V(s') under the detached value parameters (IQL's V has no target copy),
        ``[B, 1]``, and optionally its gradient w.r.t. the next observation(s),
        ``[B, obs_dim]`` (``torch.func.grad``: also under a seed-stacked ``vmap``)."""
        next_x = cat_keys(tensordict.get("next"), self.value_network.in_keys)
        params = self.value_network_params.detach()
        if not self._needs_next_value_grad:
            with torch.no_grad():
                return self._value_fn(params, next_x), None

        def summed(x: Tensor) -> tuple[Tensor, Tensor]:
            value = self._value_fn(params, x)
            return value.sum(), value

        grad, next_value = torch.func.grad(summed, has_aux=True)(next_x.detach())
        return next_value.detach(), grad

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        check_finite(tensordict, self._checked_keys())
        keys = self.tensor_keys

        log_prob = self._actor_score(
            self.actor_network_params,
            cat_keys(tensordict, self.actor_network.in_keys),
            tensordict.get(keys.action),
        )

        # Q ensembles as batched matmuls over their members: [E, B].
        q_input = cat_keys(tensordict, self.qvalue_network.in_keys)
        online_layers = self._qvalue_fn.layers(self.qvalue_network_params)
        pred_val = ensemble_forward(online_layers, q_input).squeeze(-1)
        min_q = self._q_estimate(q_input, pred_val)

        obs_v = cat_keys(tensordict, self.value_network.in_keys)
        value = self._value_fn(self.value_network_params, obs_v).squeeze(-1)

        next_value, next_value_grad = self._next_state_value(tensordict)
        shift, extra = self._value_shift(tensordict, next_value.squeeze(-1), next_value_grad)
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
        if self.qvalue_fit == "per_member":
            loss_qvalue = distance_loss(
                pred_val, target_value.expand_as(pred_val), loss_function=self.loss_function
            ).sum(0)
        else:
            loss_qvalue = distance_loss(
                pred_val.mean(0), target_value, loss_function=self.loss_function
            )
        loss_qvalue = self._reduce_loss(loss_qvalue, tensordict=tensordict)
        td_error = (pred_val - target_value).pow(2).detach()
        tensordict.set(keys.priority, td_error.max(0).values)

        out = self._output(loss_actor, loss_qvalue, loss_value, log_prob, shift, tensordict)
        for key, term in extra.items():
            reduced = key.startswith("loss_") or self.reduction == "none"
            out.set(key, self._reduce_loss(term, tensordict=tensordict) if reduced else term.mean())
        if self.reduction != "none":
            out.update(weight_diagnostics(exp_a.detach(), value.detach()))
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
        if self._probabilistic:
            out["entropy"] = -log_prob.detach().mean()
        return TensorDict(out)
