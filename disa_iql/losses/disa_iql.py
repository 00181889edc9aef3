"""DiSA-IQL: IQL with a detached, annealed uncertainty penalty in the backup and the actor."""

from __future__ import annotations

import functools
from copy import deepcopy
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from disa_iql.losses.functional import cat_keys
from disa_iql.losses.iql import FusedIQLLoss
from disa_iql.penalties import Penalty, PenaltyInputs, make_penalty


class DiSAIQLLoss(FusedIQLLoss):
    r"""DiSA-IQL loss (a :class:`torchrl.objectives.IQLLoss` subclass).

    * V loss: IQL's expectile regression, unchanged.
    * Q target: :math:`r + \gamma (1 - d) (V(s') - P(s, a))`.
    * Actor: advantage-weighted regression with :math:`A = Q(s, a) - V(s) - P(s, a)`.
    * :math:`P = \alpha_t \, \mathrm{penalty}(\cdot)` is detached;
      :math:`\alpha_t = \alpha_0 \max(0, 1 - t / T_{max})`.

    The step counter ``t`` is a buffer (``schedule_step``, in ``state_dict``, so checkpoints
    resume the schedule). Computing the loss never moves it: :class:`AlphaSchedule` steps it
    once per gradient step, as ``SoftUpdate.step()`` does the target networks
    (``Algorithm.update`` calls both).

    The public :meth:`actor_loss`, :meth:`qvalue_loss` and :meth:`value_loss` return the
    penalised terms (each from one fused pass); ``IQLLoss``'s own would be plain IQL.

    A penalty with critics of its own (``requires_critics``, the ``ensemble`` kind) gets them
    built here, from fresh copies of ``qvalue_network``'s MLP (:func:`fresh_copy`: the same
    architecture, each re-initialised from the global RNG after IQL's own networks), reads
    the batch's ``cat([s, a])`` and IQL's unpenalised TD target, and adds its ``loss_*``
    terms to the output (optimised with the others: :func:`~disa_iql.algorithms.disa_iql.
    build_disa_iql` gives its parameters an Adam group).

    Args:
        actor_network, qvalue_network, value_network: as for IQLLoss.

    Keyword Args:
        penalty: a :class:`~disa_iql.penalties.Penalty` or a registered name (built with its
            defaults).
        total_steps: :math:`T_{max}`, the real number of gradient steps of the run.
        **kwargs: IQLLoss keyword arguments (``temperature``, ``expectile``, ``num_qvalue_nets``,
            ``loss_function``, ...).
    """

    @dataclass
    class _AcceptedKeys(FusedIQLLoss._AcceptedKeys):
        """IQL's keys plus ``visit_count``: N(s, a), ``[B, 1]`` (or ``[B]``) float."""

        visit_count: NestedKey = "visit_count"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = [*FusedIQLLoss.out_keys, "penalty", "alpha"]

    def __init__(
        self,
        actor_network,
        qvalue_network,
        value_network,
        *,
        penalty: Penalty | str = "count",
        total_steps: int,
        **kwargs,
    ) -> None:
        super().__init__(actor_network, qvalue_network, value_network, **kwargs)
        if total_steps <= 0:
            raise ValueError(f"total_steps must be positive, got {total_steps}")
        self.penalty = make_penalty(penalty) if isinstance(penalty, str) else penalty
        if self.penalty.requires_critics:
            critic = getattr(self.qvalue_network, "module", self.qvalue_network)  # tensor -> Q
            self.penalty.build_networks(functools.partial(fresh_copy, critic))
        self.total_steps = int(total_steps)
        self.register_buffer("schedule_step", torch.zeros((), dtype=torch.long))

    @property
    def alpha(self) -> float:
        """alpha_t at the current ``schedule_step``."""
        progress = min(1.0, int(self.schedule_step) / self.total_steps)
        return self.penalty.alpha_0 * (1.0 - progress)

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        if self.penalty.requires_count:
            self._in_keys = sorted({*self._in_keys, self.tensor_keys.visit_count}, key=str)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        self._in_keys = None

    @property
    def _needs_next_value_grad(self) -> bool:
        return self.penalty.requires_value_grad

    def _value_shift(
        self, tensordict: TensorDictBase, next_value: Tensor, next_value_grad: Tensor | None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        count = None
        if self.penalty.requires_count:
            count = tensordict.get(self.tensor_keys.visit_count, None)
            if count is None:
                raise KeyError(
                    f"penalty {type(self.penalty).__name__} needs visitation counts N(s, a) "
                    f"at key {self.tensor_keys.visit_count!r}: the training app stores them; "
                    "with a buffer of your own, add disa_iql.counts.VisitCountTransform"
                )
            count = count.reshape(next_value.shape)
        inputs = PenaltyInputs(count=count, next_value=next_value, next_value_grad=next_value_grad)
        if self.penalty.requires_critics:  # its terms train its critics: with gradients
            inputs.qvalue_input = cat_keys(tensordict, self.qvalue_network.in_keys)
            with torch.no_grad():
                inputs.td_target = self.value_estimator.value_estimate(
                    tensordict, next_value=next_value.unsqueeze(-1)
                ).squeeze(-1)
            shape, terms = self.penalty.terms(inputs)
        else:
            with torch.no_grad():
                shape, terms = self.penalty.terms(inputs)
        return (self.alpha * shape).detach(), terms

    def _output(
        self,
        loss_actor: Tensor,
        loss_qvalue: Tensor,
        loss_value: Tensor,
        log_prob: Tensor,
        shift: Tensor | None,
        tensordict: TensorDictBase,
    ) -> TensorDictBase:
        out = super()._output(loss_actor, loss_qvalue, loss_value, log_prob, shift, tensordict)
        if self.reduction == "none":
            out.set("penalty", shift)
        else:
            out.set("penalty", shift.mean())
            out.set("alpha", torch.tensor(self.alpha))
        return out

    def _term(self, tensordict: TensorDictBase, key: str) -> tuple[Tensor, dict]:
        return self.forward(tensordict).get(key), {}

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """DiSA's actor loss (advantage A - P), as ``(loss, {})``."""
        return self._term(tensordict, "loss_actor")

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """DiSA's Q loss (target r + gamma (1 - d) (V(s') - P)), as ``(loss, {})``."""
        return self._term(tensordict, "loss_qvalue")

    def value_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict]:
        """IQL's expectile V loss (the penalty does not enter it), as ``(loss, {})``."""
        return self._term(tensordict, "loss_value")


def fresh_copy(module: nn.Module) -> nn.Module:
    """A deep copy of ``module`` with every submodule's ``reset_parameters`` called: the same
    architecture, a new initialisation from the global RNG."""
    copy = deepcopy(module)
    for sub in copy.modules():
        if callable(getattr(sub, "reset_parameters", None)):
            sub.reset_parameters()
    return copy


class AlphaSchedule:
    """Advances a :class:`DiSAIQLLoss`'s alpha_t by one gradient step per :meth:`step`."""

    def __init__(self, loss: DiSAIQLLoss) -> None:
        self.loss = loss

    def step(self) -> None:
        self.loss.schedule_step += 1
