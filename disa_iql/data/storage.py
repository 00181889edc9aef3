"""Open a dataset read-only: validated, copy-on-write mapped, behind a read-only storage.

``TensorDict.load_memmap`` maps directory datasets write-through (and extends a truncated file
with zeros), so ``open_dataset`` maps each validated file itself with
``torch.from_file(shared=False)`` (a private, copy-on-write mapping: in-place writes stay in
this process and never reach the file) and wraps the data in ``ReadOnlyTensorStorage``, whose
writes (``extend``, ``add``, ``update_if_present``, ``load_state_dict``) raise.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import cached_property
from pathlib import Path
from typing import NoReturn

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage
from torchrl.envs import Transform

from disa_iql.data.layout import FIELDS, key_name
from disa_iql.data.normalize import NormStats, episode_returns
from disa_iql.data.preprocess import Preprocess, preprocess_transform
from disa_iql.data.validate import check_arrays, check_contents, read_metadata
from disa_iql.data.writer import recover


class ReadOnlyTensorStorage(TensorStorage):
    """A ``TensorStorage`` that refuses every write: datasets on disk are immutable."""

    def _refuse(self, *args, **kwargs) -> NoReturn:
        raise PermissionError(
            "this replay buffer wraps a read-only offline dataset; copy the data "
            "(e.g. TensorDictReplayBuffer(storage=LazyTensorStorage(n)).extend(...)) to modify it"
        )

    set = _refuse
    _apply_conditional_patch = _refuse
    load_state_dict = _refuse


class OfflineDataset:
    """A validated dataset opened read-only.

    Attributes:
        path: dataset directory. metadata: parsed ``metadata.json``.
        data: TensorDict [N] of transitions (copy-on-write mapped; see module docstring).
        stats: normalisation statistics (``NormStats``).
    """

    def __init__(self, path: Path, metadata: dict, data: TensorDict) -> None:
        self.path = path
        self.metadata = metadata
        self.data = data
        self.stats = NormStats.from_dict(metadata["normalization"])

    def __len__(self) -> int:
        return len(self.data)

    def __repr__(self) -> str:
        m = self.metadata
        return (
            f"OfflineDataset({str(self.path)!r}, episodes={m['n_episodes']}, "
            f"transitions={m['n_transitions']}, goal_region={m['env']['goal_region']!r})"
        )

    @property
    def n_episodes(self) -> int:
        return int(self.metadata["n_episodes"])

    @cached_property
    def episode_return_range(self) -> tuple[float, float]:
        """``(R_min, R_max)``: the smallest and largest undiscounted episode return of the
        loaded data (:func:`~disa_iql.data.normalize.episode_returns`; computed once, on first
        use, the same bits on every call; ``metadata.json``'s ``summary.return_min`` /
        ``return_max`` come from the same function)."""
        returns = episode_returns(self.data)
        return float(returns.min()), float(returns.max())

    def normalizer(self, preprocess: Preprocess | None = None) -> Transform:
        """The transform of ``preprocess`` (default ``Preprocess()``) with this dataset's
        statistics: actions to [-1, 1], rewards, time limits, observations (for
        ``preprocess.reward=return_range`` also :attr:`episode_return_range`)."""
        prep = preprocess or Preprocess()
        returns = self.episode_return_range if prep.reward == "return_range" else None
        return preprocess_transform(self.stats, prep, returns)

    def replay_buffer(
        self,
        batch_size: int = 256,
        normalize: bool = True,
        transform: Transform | None = None,
        generator: torch.Generator | None = None,
        preprocess: Preprocess | None = None,
        **kwargs,
    ) -> TensorDictReplayBuffer:
        """A ``TensorDictReplayBuffer`` over the (read-only) data, uniform sampling by default.

        ``normalize`` prepends ``normalizer(preprocess)``; ``transform`` is appended after it;
        other keyword arguments (``sampler``, ``prefetch``, ...) go to
        ``TensorDictReplayBuffer``.
        """
        buffer = TensorDictReplayBuffer(
            storage=ReadOnlyTensorStorage(self.data),
            batch_size=batch_size,
            generator=generator,
            **kwargs,
        )
        if normalize:
            buffer.append_transform(self.normalizer(preprocess))
        if transform is not None:
            buffer.append_transform(transform)
        return buffer

    def sample(
        self, batch_size: int, generator: torch.Generator | None = None, normalize: bool = False
    ) -> TensorDict:
        """``batch_size`` transitions drawn uniformly with replacement (a copy), [batch_size]."""
        index = torch.randint(len(self), (batch_size,), generator=generator)
        batch = self.data[index]
        return self.normalizer()(batch) if normalize else batch

    def iterate(
        self,
        batch_size: int,
        shuffle: bool = False,
        generator: torch.Generator | None = None,
        normalize: bool = False,
    ) -> Iterator[TensorDict]:
        """One pass over every transition in batches (copies; the last one may be smaller)."""
        n = len(self)
        order = torch.randperm(n, generator=generator) if shuffle else None
        for start in range(0, n, batch_size):
            if order is None:
                batch = self.data[start : start + batch_size].clone()
            else:
                batch = self.data[order[start : start + batch_size]]
            yield self.normalizer()(batch) if normalize else batch


def map_arrays(path: Path, metadata: dict) -> TensorDict:
    """The dataset's arrays as a TensorDict [N] of private (copy-on-write) file mappings."""
    n = int(metadata["n_transitions"])
    data = TensorDict(batch_size=[n])
    for field in FIELDS:
        entry = metadata["arrays"][key_name(field.key)]
        shape = torch.Size(entry["shape"])
        tensor = torch.from_file(
            str(path / entry["file"]), shared=False, size=shape.numel(), dtype=field.dtype
        )
        data.set(field.key, tensor.view(shape))
    return data


def open_dataset(path: str | Path, checksums: bool = True) -> OfflineDataset:
    """Validate and open the dataset at ``path`` read-only; raises ``DatasetError`` if broken.

    ``checksums=False`` skips the SHA-256 pass (a few seconds on the default datasets); the
    shape, size, value and episode-boundary checks always run. If nothing is at ``path`` but
    an interrupted overwrite left the previous dataset aside, it is moved back first (with a
    warning).
    """
    path = Path(path).absolute()
    if not path.exists():
        recover(path)
    metadata = read_metadata(path)
    check_arrays(path, metadata, checksums=checksums)
    data = map_arrays(path, metadata)
    check_contents(path, data, metadata)
    return OfflineDataset(path, metadata, data)
