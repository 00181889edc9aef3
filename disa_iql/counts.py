"""Visitation counts N(s, a) by locality-sensitive hashing, and a replay-buffer transform.

Each of ``num_tables`` tables quantises ``m`` random projections of the z-scored (s, a) with
random offsets, ``floor((x W + b) / w)`` (E2LSH, p-stable hashing): bins are cells of a
randomly rotated and shifted grid of width ``w`` (in standard deviations), so the count reflects
local density and is not scale-invariant like sign-SimHash. The count of a transition is the
median over the tables of the size of its bin. The width is tuned on the dataset (bisection)
so that the median count hits ``target_median`` (default 20).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.envs import Transform

_MIX_PRIME = 0x9E3779B97F4A7C15 - (1 << 64)  # golden-ratio multiplier as a signed int64


@dataclass
class CountStats:
    """Summary of per-transition counts over a dataset."""

    median_count: float
    singleton_share: float  # fraction of transitions with N = 1
    occupied_bins: int  # distinct bins, mean over tables
    bin_width: float  # in standard deviations of the z-scored (s, a)


class VisitationCounter:
    """Hash-based N(s, a) over a fixed dataset.

    Args:
        num_tables: hash tables (odd, so the median is a count); 5 by default.
        num_projections: projections per table; ``None`` uses the (s, a) dimension.
        bin_width: grid width in standard deviations, or ``None`` to tune it on the data.
        target_median: median count aimed at when tuning ``bin_width``.
        seed: seed of the projections and offsets.
    """

    def __init__(
        self,
        num_tables: int = 5,
        num_projections: int | None = None,
        bin_width: float | None = None,
        target_median: float = 20.0,
        seed: int = 0,
    ) -> None:
        if num_tables < 1 or num_tables % 2 == 0:
            raise ValueError(f"num_tables must be odd and >= 1, got {num_tables}")
        self.num_tables = num_tables
        self.num_projections = num_projections
        self.bin_width = bin_width
        self.target_median = target_median
        self.seed = seed
        self._keys: list[Tensor] = []  # per table: sorted unique bin keys
        self._sizes: list[Tensor] = []  # per table: transitions in each bin

    def _features(self, observation: Tensor, action: Tensor) -> Tensor:
        x = torch.cat([observation, action], dim=-1).to(torch.float64)
        return (x - self._mean) / self._std

    def _bin_keys(self, x: Tensor, table: int) -> Tensor:
        """int64 key of each row's bin in one table; ``x`` is ``[N, D]`` z-scored."""
        cells = torch.floor(x @ self._proj[table] / self.bin_width + self._offset[table])
        key = torch.zeros(x.shape[0], dtype=torch.long)
        for column in cells.long().unbind(-1):  # polynomial mix, wraps modulo 2**64
            key = key * _MIX_PRIME + column
        return key

    def fit(self, observation: Tensor, action: Tensor) -> CountStats:
        """Build the tables on a dataset (``[N, obs_dim]``, ``[N, act_dim]``)."""
        x = torch.cat([observation, action], dim=-1).to(torch.float64)
        self._mean = x.mean(0)
        self._std = x.std(0).clamp_min(1e-6)
        x = (x - self._mean) / self._std
        m = self.num_projections or x.shape[-1]
        gen = torch.Generator().manual_seed(self.seed)
        self._proj = torch.randn(self.num_tables, x.shape[-1], m, generator=gen, dtype=x.dtype)
        self._offset = torch.rand(self.num_tables, m, generator=gen, dtype=x.dtype)
        if self.bin_width is None:
            self.bin_width = self._tune_width(x)
        self._keys, self._sizes = [], []
        for table in range(self.num_tables):
            keys, sizes = torch.unique(self._bin_keys(x, table), return_counts=True)
            self._keys.append(keys)
            self._sizes.append(sizes)
        counts = self._median_count(x)
        return CountStats(
            median_count=counts.median().item(),
            singleton_share=(counts == 1).double().mean().item(),
            occupied_bins=round(sum(k.numel() for k in self._keys) / self.num_tables),
            bin_width=self.bin_width,
        )

    def _tune_width(self, x: Tensor, iterations: int = 30) -> float:
        """Bisect log(width) until table 0's median count is ``target_median``."""
        lo, hi = -8.0, 8.0
        for _ in range(iterations):
            self.bin_width = float(torch.tensor((lo + hi) / 2).exp2())
            _, inverse, sizes = torch.unique(
                self._bin_keys(x, 0), return_inverse=True, return_counts=True
            )
            if sizes[inverse].double().median().item() < self.target_median:
                lo = (lo + hi) / 2
            else:
                hi = (lo + hi) / 2
        return float(torch.tensor(hi).exp2())

    def _median_count(self, x: Tensor) -> Tensor:
        per_table = []
        for table in range(self.num_tables):
            keys, sizes = self._keys[table], self._sizes[table]
            key = self._bin_keys(x, table)
            pos = torch.searchsorted(keys, key).clamp_max(keys.numel() - 1)
            per_table.append(torch.where(keys[pos] == key, sizes[pos], 0))
        return torch.stack(per_table).median(0).values

    def counts(self, observation: Tensor, action: Tensor) -> Tensor:
        """N(s, a) for each row, ``[N]`` float32; pairs in no occupied bin get 0."""
        if not self._keys:
            raise RuntimeError("VisitationCounter.fit must run before counts()")
        return self._median_count(self._features(observation, action)).to(torch.float32)


class VisitCountTransform(Transform):
    """Replay-buffer transform writing N(s, a) ``[B, 1]`` into every sampled batch.

    Use ``buffer.append_transform(VisitCountTransform(counter))`` with a fitted counter: the
    sampled (s, a) is hashed with the dataset's tables, which gives each stored transition its
    precomputed count.
    """

    def __init__(
        self,
        counter: VisitationCounter,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        out_key: NestedKey = "visit_count",
    ) -> None:
        super().__init__(in_keys=[observation_key, action_key], out_keys=[out_key])
        self.counter = counter

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, act = (tensordict.get(key) for key in self.in_keys)
        batch = obs.shape[:-1]
        counts = self.counter.counts(obs.reshape(-1, obs.shape[-1]), act.reshape(-1, act.shape[-1]))
        tensordict.set(self.out_keys[0], counts.reshape(*batch, 1))
        return tensordict

    _call = forward
