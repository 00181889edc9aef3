"""Input validation shared by the losses."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey


def check_finite(tensordict: TensorDictBase, keys: Iterable[NestedKey]) -> None:
    """Raise ``ValueError`` naming the first floating-point key holding NaN or inf."""
    for key in keys:
        value = tensordict.get(key, None)
        if value is None or not value.is_floating_point():
            continue
        if not torch.isfinite(value).all():
            raise ValueError(f"batch key {key!r} contains NaN or inf values")
