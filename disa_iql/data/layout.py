"""On-disk layout of an offline dataset (docs/design.md section 4.3): keys, dtypes, shapes,
file names.

A dataset is a directory holding a tensordict memmap (``TensorDict.load_memmap(path)`` reads
it: ``meta.json``, one ``<key>.memmap`` file per array, ``next/`` for the ``next`` entries) and
``metadata.json``, written last, which lists every array with its shape, dtype, size and
SHA-256. Rows are transitions in TorchRL's convention, episodes contiguous and in order.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from disa_iql.errors import ConfigError, DatasetError

METADATA_FILE = "metadata.json"
FORMAT = "disa-iql-offline-dataset"
FORMAT_VERSION = 1
#: float dtype of every stored float array (the env may run in float64)
FLOAT_DTYPE = torch.float32

NestedKey = tuple[str, ...]


class DatasetExistsError(DatasetError, FileExistsError):
    """Something is already at a dataset's output path and may not be replaced."""


def check_dataset_name(name: object, key: str = "dataset.name") -> str:
    """``name`` if it is a plain directory name (not empty, no path separator, no leading
    ``.``: no ``..``, no hidden name); else ``ConfigError`` naming ``key``."""
    if not isinstance(name, str) or not name or name[0] == "." or any(c in name for c in "/\\\0"):
        raise ConfigError(
            f"{key}={name!r} is not a valid dataset name: it must be a non-empty directory name "
            "without path separators that does not start with '.' (e.g. my_dataset; the "
            "parent directory is chosen separately, e.g. with out_dir)"
        )
    return name


@dataclass(frozen=True)
class Field:
    """One stored array: key, dtype and trailing shape (``"obs"`` / ``"act"`` = env sizes)."""

    key: NestedKey
    dtype: torch.dtype
    trailing: tuple[int | str, ...]


FIELDS: tuple[Field, ...] = (
    Field(("observation",), FLOAT_DTYPE, ("obs",)),
    Field(("action",), FLOAT_DTYPE, ("act",)),
    Field(("goal",), FLOAT_DTYPE, (2,)),
    Field(("episode",), torch.int64, ()),
    Field(("step",), torch.int64, ()),
    Field(("next", "observation"), FLOAT_DTYPE, ("obs",)),
    Field(("next", "reward"), FLOAT_DTYPE, (1,)),
    Field(("next", "done"), torch.bool, (1,)),
    Field(("next", "terminated"), torch.bool, (1,)),
    Field(("next", "truncated"), torch.bool, (1,)),
    Field(("next", "success"), torch.bool, (1,)),
)
KEYS: tuple[NestedKey, ...] = tuple(f.key for f in FIELDS)


def key_name(key: NestedKey) -> str:
    """``("next", "reward")`` -> ``"next/reward"`` (the name used in metadata.json)."""
    return "/".join(key)


def dtype_name(dtype: torch.dtype) -> str:
    """``torch.float32`` -> ``"float32"``."""
    return str(dtype).removeprefix("torch.")


def expected_arrays(n: int, obs_dim: int, act_dim: int) -> dict[str, tuple[list[int], str]]:
    """``{"next/reward": ([n, 1], "float32"), ...}`` for ``n`` transitions."""
    sizes = {"obs": obs_dim, "act": act_dim}
    return {
        key_name(f.key): ([n, *(sizes.get(d, d) for d in f.trailing)], dtype_name(f.dtype))
        for f in FIELDS
    }
