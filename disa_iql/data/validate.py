"""Checks run when a dataset is opened; each failure raises ``DatasetError`` naming the file.

Order: ``metadata.json`` (present, parseable, complete, right format) -> array files (every
key listed with the expected shape and dtype, file present and of the exact size, tensordict's
``meta.json`` in agreement, SHA-256 unchanged) -> contents (finite floats, episode boundaries).
File sizes are checked before anything is memory-mapped: ``TensorDict.load_memmap`` would
silently extend a truncated file with zeros.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from tensordict import TensorDictBase

from disa_iql.data.layout import (
    FIELDS,
    FORMAT,
    FORMAT_VERSION,
    METADATA_FILE,
    DatasetError,
    expected_arrays,
    key_name,
)
from disa_iql.data.writer import sha256_file

REGENERATE = "regenerate it with `python -m disa_iql.data generate`"


def read_metadata(path: Path) -> dict:
    """Parse ``path/metadata.json`` and check the completion marker and format."""
    file = path / METADATA_FILE
    if not path.is_dir():
        raise DatasetError(f"{path}: no dataset directory here; {REGENERATE}")
    if not file.is_file():
        raise DatasetError(
            f"{file}: missing. The dataset is incomplete (an interrupted or failed write leaves "
            f"no metadata.json); {REGENERATE}"
        )
    try:
        meta = json.loads(file.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{file}: not valid JSON ({err}); {REGENERATE}") from None
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{file}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{file}: format_version {meta.get('format_version')!r}; this code reads version "
            f"{FORMAT_VERSION}; {REGENERATE}"
        )
    if meta.get("complete") is not True:
        raise DatasetError(f"{file}: no completion marker (the write did not finish); {REGENERATE}")
    for name in ("n_transitions", "n_episodes", "obs_dim", "act_dim", "arrays"):
        if name not in meta:
            raise DatasetError(f"{file}: required entry {name!r} is missing; {REGENERATE}")
    return meta


def check_arrays(path: Path, meta: dict, checksums: bool = True) -> None:
    """Every expected key is listed, has the right shape / dtype and an intact file."""
    listed = meta["arrays"]
    expected = expected_arrays(meta["n_transitions"], meta["obs_dim"], meta["act_dim"])
    for name, (shape, dtype) in expected.items():
        if name not in listed:
            raise DatasetError(f"{path / METADATA_FILE}: key {name!r} is missing; {REGENERATE}")
        entry = listed[name]
        file = path / entry["file"]
        if entry["shape"] != shape or entry["dtype"] != dtype:
            raise DatasetError(
                f"{file}: key {name!r} has shape {entry['shape']} and dtype {entry['dtype']}, "
                f"expected shape {shape} and dtype {dtype}; {REGENERATE}"
            )
        if not file.is_file():
            raise DatasetError(f"{file}: missing (key {name!r}); {REGENERATE}")
        size = file.stat().st_size
        if size != entry["nbytes"]:
            raise DatasetError(
                f"{file}: {size} bytes, expected {entry['nbytes']} (truncated or interrupted "
                f"write?); {REGENERATE}"
            )
        _check_tensordict_meta(file, name.rsplit("/", 1)[-1], shape, dtype)
        if checksums and sha256_file(file) != entry["sha256"]:
            raise DatasetError(
                f"{file}: content changed since it was written (SHA-256 mismatch); {REGENERATE}"
            )


def _check_tensordict_meta(file: Path, leaf: str, shape: list[int], dtype: str) -> None:
    """tensordict's own ``meta.json`` (read by ``load_memmap``) agrees with metadata.json."""
    meta_file = file.parent / "meta.json"
    try:
        entry = json.loads(meta_file.read_text())[leaf]
    except (OSError, json.JSONDecodeError, KeyError) as err:
        raise DatasetError(f"{meta_file}: unreadable or without {leaf!r} ({err!r})") from None
    if entry.get("shape") != shape or entry.get("dtype") != f"torch.{dtype}":
        raise DatasetError(
            f"{meta_file}: {leaf!r} is recorded with shape {entry.get('shape')} and dtype "
            f"{entry.get('dtype')}, but metadata.json says {shape} {dtype}; {REGENERATE}"
        )


def check_contents(path: Path, data: TensorDictBase, meta: dict) -> None:
    """Finite floats; episodes contiguous, steps 0..L-1, done exactly on each last step."""
    arrays = meta["arrays"]

    def fail(name: str, problem: str) -> DatasetError:
        return DatasetError(f"{path / arrays[name]['file']}: {problem}; {REGENERATE}")

    for field in FIELDS:
        if field.dtype.is_floating_point:
            bad = ~torch.isfinite(data.get(field.key))
            if bool(bad.any()):
                row = int(bad.reshape(len(data), -1).any(-1).nonzero()[0])
                raise fail(key_name(field.key), f"NaN or inf (first at row {row})")
    episode, step = data.get("episode"), data.get("step")
    done = data.get(("next", "done"))[:, 0]
    n = len(data)
    last = torch.ones(n, dtype=torch.bool)
    last[:-1] = episode[1:] != episode[:-1]
    first = torch.roll(last, 1)
    checks = (
        ("next/done", done != last, "done must be set on the last step of each episode only"),
        ("step", first & (step != 0), "an episode does not start at step 0"),
        ("step", ~first & (step != torch.roll(step, 1) + 1), "steps of an episode not consecutive"),
    )
    for name, bad, problem in checks:
        if bool(bad.any()):
            raise fail(name, f"episode boundaries do not line up: {problem} (row {_first(bad)})")
    ids = episode[last]
    if len(ids) != meta["n_episodes"] or bool((ids != torch.arange(len(ids))).any()):
        raise fail(
            "episode",
            f"episode ids are not 0..{meta['n_episodes'] - 1} in order (found {len(ids)} episodes)",
        )
    obs, next_obs = data.get("observation"), data.get(("next", "observation"))
    mismatch = (next_obs[:-1] != obs[1:]).any(-1) & ~last[:-1]
    if bool(mismatch.any()):
        raise fail(
            "next/observation",
            f"differs from the next row's observation within an episode (row {_first(mismatch)})",
        )
    terminated, truncated = data.get(("next", "terminated")), data.get(("next", "truncated"))
    if bool((done != (terminated | truncated)[:, 0]).any()):
        raise fail("next/done", "done != terminated | truncated")


def _first(mask: torch.Tensor) -> int:
    return int(mask.nonzero()[0])
