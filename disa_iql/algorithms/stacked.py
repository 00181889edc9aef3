"""Seeds stacked into one job: S runs of one algorithm config trained as one vmapped ensemble.

:class:`StackedAlgorithm` takes S :class:`~disa_iql.algorithms.base.Algorithm` of the same
config, each built after its own ``torch.manual_seed`` (independent initialisation), and
moves every learned parameter and target network of their losses into one storage with a
leading seed axis ``[S, ...]``. Each member's tensors become views of its slice, so a
member's ``loss.state_dict()``, its actor (evaluation) and its ``SoftUpdate`` read and write
the stacked storage, and a member checkpoint is the single-seed run's checkpoint.

One step evaluates the first member's loss with ``torch.func.vmap`` over the seed axis (the
parameters of seed k on the batch of seed k: ``[S, B]``, drawn with seed k's own sampler),
backpropagates the sum of the per-seed losses (seed k's gradient is its own loss's) and
steps one optimiser over the stacked parameters. Adam is elementwise, so its stacked state
is the S single-seed states side by side (:class:`MemberOptimizer` reads and writes one
slice). The losses' other buffers (DiSA-IQL's ``schedule_step``, gamma) are the same for
every seed and stay the first member's.

Only algorithms built with ``stackable=True`` are stacked: BC, IQL and DiSA-IQL draw nothing
inside the loss, so their stacked seeds follow their single-seed runs to float tolerance
(``tests/test_stacked.py``). A loss that samples inside (CQL's sampled actions, TD3+BC's
target noise) cannot: ``torch.distributions`` cannot draw per seed under ``vmap``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from disa_iql.algorithms.base import Algorithm
from disa_iql.losses.checks import check_finite, finite_checked


def stacked_keys(loss: nn.Module) -> list[NestedKey]:
    """The leaves of ``loss`` that differ between seeds: learned parameters and target
    networks (``target_*``)."""
    params = TensorDict.from_module(loss)
    return [
        key
        for key, value in params.items(True, True)
        if isinstance(value, nn.Parameter) or key[0].startswith("target_")
    ]


class MemberOptimizer:
    """Seed ``index``'s optimiser state inside a :class:`StackedAlgorithm`, with the
    ``state_dict`` / ``load_state_dict`` of the single-seed run's optimiser."""

    def __init__(self, stacked: StackedAlgorithm, index: int) -> None:
        self.stacked, self.index = stacked, index

    def state_dict(self) -> dict[str, Any]:
        """The stacked optimiser's state dict with every per-parameter tensor at this seed's
        slice (scalar entries such as Adam's ``step`` are shared)."""
        full = self.stacked.optimizer.state_dict()
        state = {
            i: {
                name: value[self.index] if torch.is_tensor(value) and value.ndim else value
                for name, value in entry.items()
            }
            for i, entry in full["state"].items()
        }
        return {"state": state, "param_groups": full["param_groups"]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Hold this seed's state until every seed's is given, then load them stacked."""
        self.stacked.load_member_optimizer_state(self.index, state_dict)


@dataclass
class StackedAlgorithm(Algorithm):
    """S members of one config as one :class:`Algorithm` over batches ``[S, B]``: ``update``
    returns the loss terms ``[S]``. Build with :meth:`of`."""

    members: tuple[Algorithm, ...] = ()
    params: TensorDictBase | None = None  # [S]: the stacked leaves of stacked_keys
    _pending: dict[int, dict] = field(default_factory=dict)

    @classmethod
    def of(cls, members: Sequence[Algorithm]) -> StackedAlgorithm:
        """Stack ``members`` (>= 1, of one algorithm config, none updated yet or all at the
        same step); their losses' tensors become views of the stacked storage and their
        ``optimizer`` a :class:`MemberOptimizer`."""
        first = members[0]
        kinds = {(type(m.loss), m.sequential_terms, m.logged_only) for m in members}
        if len(kinds) != 1:
            raise ValueError("stacked seeds must be runs of one algorithm config")
        if not first.stackable:
            raise ValueError(
                f"{first.name} is not stackable (Algorithm.stackable: its loss may "
                "draw random numbers, which vmap cannot draw per seed): train its "
                "seeds one per job (seed=0,1,2 in a multirun) instead of "
                "seeds=[...]"
            )
        keys = stacked_keys(first.loss)
        leaves = [TensorDict.from_module(m.loss).select(*keys) for m in members]
        params = torch.stack([td.detach() for td in leaves]).contiguous()
        params = params.apply(
            lambda t, p: nn.Parameter(t) if isinstance(p, nn.Parameter) else t, leaves[0]
        )
        for index, td in enumerate(leaves):
            for key in keys:
                td.get(key).data = params.get(key).data[index]
        stacked = cls(
            name=first.name,
            loss=first.loss,
            optimizer=_stacked_optimizer(first, params),
            actor=first.actor,
            schedules=tuple(s for m in members for s in m.schedules),
            logged_only=first.logged_only,
            matmul_dtype=first.matmul_dtype,
            emulate_bf16=first.emulate_bf16,
            sequential_terms=first.sequential_terms,
            members=tuple(members),
            params=params,
        )
        for index, member in enumerate(members):
            member.optimizer = MemberOptimizer(stacked, index)  # type: ignore[assignment]
        return stacked

    def _forward(self, batch: TensorDictBase) -> TensorDictBase:
        """The first member's loss per seed: ``batch`` ``[S, B]`` -> scalars ``[S]``."""
        check_finite(batch, list(batch.keys(True, True)))
        loss = self.loss

        def one_seed(params: TensorDictBase, seed_batch: TensorDictBase) -> TensorDictBase:
            with params.to_module(loss):
                return Algorithm._forward(self, seed_batch)

        try:
            with finite_checked():
                return torch.func.vmap(one_seed)(self.params, batch)
        except RuntimeError as error:
            if "randomness" not in str(error):
                raise
            raise TypeError(
                f"{self.name}'s loss draws random numbers, so it cannot be stacked: "
                "build it with Algorithm(..., stackable=False) and train its seeds "
                "one per job"
            ) from error

    def _step(self, loss: Tensor) -> None:
        """One optimiser step on the sum over seeds (each seed's gradient is its own)."""
        super()._step(loss.sum())

    def load_member_optimizer_state(self, index: int, state_dict: dict[str, Any]) -> None:
        """Record seed ``index``'s optimiser state; with every seed's, load them stacked
        (all at the same Adam step, as runs resumed from the same step are)."""
        self._pending[index] = state_dict
        if len(self._pending) < len(self.members):
            return
        states = [self._pending[i] for i in range(len(self.members))]
        self._pending.clear()
        stacked_state = {}
        for i, entry in states[0]["state"].items():
            stacked_state[i] = {}
            for name, value in entry.items():
                values = [s["state"][i][name] for s in states]
                if torch.is_tensor(value) and value.ndim:
                    stacked_state[i][name] = torch.stack(values)
                elif any(
                    not torch.equal(torch.as_tensor(v), torch.as_tensor(value)) for v in values
                ):
                    raise ValueError(
                        f"stacked seeds differ in optimiser {name!r}; resume them "
                        "from checkpoints of the same step"
                    )
                else:
                    stacked_state[i][name] = value
        self.optimizer.load_state_dict(
            {"state": stacked_state, "param_groups": states[0]["param_groups"]}
        )


def _stacked_optimizer(first: Algorithm, params: TensorDictBase) -> torch.optim.Optimizer:
    """``first.optimizer``'s class, groups and hyperparameters over the stacked parameters."""
    source = TensorDict.from_module(first.loss)
    key_of = {id(source.get(key)): key for key in params.keys(True, True)}
    groups = []
    for group in first.optimizer.param_groups:
        try:
            stacked = [params.get(key_of[id(p)]) for p in group["params"]]
        except KeyError:
            raise TypeError(
                "the optimiser holds a tensor outside the loss's parameters; "
                "such an algorithm cannot be stacked"
            ) from None
        groups.append({**{k: v for k, v in group.items() if k != "params"}, "params": stacked})
    return type(first.optimizer)(groups, **first.optimizer.defaults)
