"""Input validation shared by the losses."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

#: set while the caller has already checked the batch (a vmapped loss cannot branch on data)
_CHECKED: ContextVar[bool] = ContextVar("batch_checked", default=False)


@contextmanager
def finite_checked() -> Iterator[None]:
    """Within the block :func:`check_finite` is a no-op: for a caller that checked the whole
    batch itself before evaluating a loss under ``torch.func.vmap`` (seed-stacked runs)."""
    token = _CHECKED.set(True)
    try:
        yield
    finally:
        _CHECKED.reset(token)


def check_finite(tensordict: TensorDictBase, keys: Iterable[NestedKey]) -> None:
    """Raise ``ValueError`` naming the first floating-point key holding NaN or inf."""
    if _CHECKED.get():
        return
    for key in keys:
        value = tensordict.get(key, None)
        if value is None or not value.is_floating_point():
            continue
        if not torch.isfinite(value).all():
            raise ValueError(f"batch key {key!r} contains NaN or inf values")
