"""Checks run when a dataset is opened; each failure raises ``DatasetError`` naming the file.

Order: ``metadata.json`` (present, a JSON object, complete, right format, sizes and
normalisation statistics consistent with the env) -> array files (every key listed with the
expected shape and dtype, file inside the dataset directory and of the exact size
``prod(shape) * itemsize``, tensordict's ``meta.json`` in agreement, SHA-256 unchanged) ->
contents (finite floats, actions and rewards within the recorded ranges, episode boundaries).
File sizes are checked before anything is memory-mapped: ``TensorDict.load_memmap`` would
silently extend a truncated file with zeros.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import torch
from tensordict import TensorDictBase

from disa_iql.data.layout import (
    FIELDS,
    FORMAT,
    FORMAT_VERSION,
    KEYS,
    METADATA_FILE,
    DatasetError,
    expected_arrays,
    key_name,
)
from envs.factory import action_bounds
from envs.soft_snake import ACTION_DIMS, ACTION_MODES, OBS_DIMS

REGENERATE = "regenerate it with `python -m disa_iql.data generate`"
#: entries every ``metadata.json["arrays"][key]`` holds
ARRAY_ENTRY_KEYS = ("file", "shape", "dtype", "nbytes", "sha256")
#: the files and directories of a dataset (anything else in it is not ours)
DATASET_FILES = frozenset(
    {METADATA_FILE, "meta.json", "next/meta.json", *(f"{key_name(k)}.memmap" for k in KEYS)}
)
DATASET_DIRS = frozenset({"next"})
#: slack of the action bounds check (actions mapped back to env units are rounded)
ACTION_SLACK = 1e-6


def sha256_file(path: Path, block: int = 1 << 22) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while data := f.read(block):
            digest.update(data)
    return digest.hexdigest()


def read_metadata(path: Path) -> dict:
    """Parse ``path/metadata.json``: completion marker, format, sizes, normalisation."""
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
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DatasetError(f"{file}: not valid JSON ({err}); {REGENERATE}") from None
    if not isinstance(meta, dict):
        raise DatasetError(
            f"{file}: holds a JSON {'null' if meta is None else type(meta).__name__}, expected "
            f"an object; {REGENERATE}"
        )
    if meta.get("format") != FORMAT:
        raise DatasetError(f"{file}: format is {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise DatasetError(
            f"{file}: format_version {meta.get('format_version')!r}; this code reads version "
            f"{FORMAT_VERSION}; {REGENERATE}"
        )
    if meta.get("complete") is not True:
        raise DatasetError(f"{file}: no completion marker (the write did not finish); {REGENERATE}")
    for name in ("n_transitions", "n_episodes", "obs_dim", "act_dim", "arrays", "normalization"):
        if name not in meta:
            raise DatasetError(f"{file}: required entry {name!r} is missing; {REGENERATE}")
    for name in ("n_transitions", "n_episodes", "obs_dim", "act_dim"):
        value = meta[name]
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise DatasetError(f"{file}: {name} = {value!r}, expected a positive integer")
    if meta["n_episodes"] > meta["n_transitions"]:
        raise DatasetError(f"{file}: n_episodes > n_transitions; {REGENERATE}")
    if not isinstance(meta["arrays"], dict):
        raise DatasetError(f"{file}: 'arrays' is not a JSON object; {REGENERATE}")
    check_normalization(file, meta)
    return meta


def _env_action_bounds(file: Path, meta: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """The env's action bounds for ``meta["env"]["action_mode"]`` (dims checked too)."""
    env = meta.get("env")
    mode = env.get("action_mode") if isinstance(env, dict) else None
    if mode not in ACTION_MODES:
        raise DatasetError(
            f"{file}: env.action_mode is {mode!r}, expected one of {list(ACTION_MODES)}"
        )
    dims = {"act_dim": ACTION_DIMS[mode], "obs_dim": OBS_DIMS[mode]}
    for name, dim in dims.items():
        if meta[name] != dim:
            raise DatasetError(
                f"{file}: {name} = {meta[name]}, but action mode {mode!r} has {dim}; {REGENERATE}"
            )
    return action_bounds(mode, torch.float64)


def check_normalization(file: Path, meta: dict) -> None:
    """``meta["normalization"]``: finite, of the env's sizes, low < high, min < max, std >= 0."""
    norm = meta["normalization"]
    if not isinstance(norm, dict):
        raise DatasetError(f"{file}: 'normalization' is not a JSON object; {REGENERATE}")
    sizes = {"action_low": meta["act_dim"], "action_high": meta["act_dim"]}
    sizes |= {"reward_min": None, "reward_max": None}
    sizes |= {"obs_mean": meta["obs_dim"], "obs_std": meta["obs_dim"]}
    values = {}
    for name, size in sizes.items():
        if name not in norm:
            raise DatasetError(f"{file}: normalization.{name} is missing; {REGENERATE}")
        value = norm[name]
        items = [value] if size is None else value if isinstance(value, list) else None
        if (
            items is None
            or (size is not None and len(items) != size)
            or not all(_finite_number(x) for x in items)
        ):
            expected = "a finite number" if size is None else f"a list of {size} finite numbers"
            raise DatasetError(
                f"{file}: normalization.{name} = {value!r}, expected {expected}; {REGENERATE}"
            )
        values[name] = torch.tensor(items, dtype=torch.float64)
    low, high = values["action_low"], values["action_high"]
    problems = (
        (bool((low >= high).any()), "action_low must be < action_high in every dimension"),
        (bool(values["reward_min"] >= values["reward_max"]), "reward_min must be < reward_max"),
        (bool((values["obs_std"] < 0).any()), "obs_std must be >= 0"),
    )
    for bad, problem in problems:
        if bad:
            raise DatasetError(f"{file}: normalization: {problem}; {REGENERATE}")
    env_low, env_high = _env_action_bounds(file, meta)
    if bool((low < env_low - 1e-6).any() or (high > env_high + 1e-6).any()):
        raise DatasetError(
            f"{file}: normalization action bounds [{low.tolist()}, {high.tolist()}] lie outside "
            f"the env's [{env_low.tolist()}, {env_high.tolist()}]; {REGENERATE}"
        )


def _finite_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _array_file(path: Path, name: str, entry: object) -> Path:
    """The file of ``arrays[name]``, checked to be listed completely and inside ``path``."""
    meta_file = path / METADATA_FILE
    if not isinstance(entry, dict):
        raise DatasetError(f"{meta_file}: arrays.{name} is not a JSON object; {REGENERATE}")
    for key in ARRAY_ENTRY_KEYS:
        if key not in entry:
            raise DatasetError(f"{meta_file}: arrays.{name}.{key} is missing; {REGENERATE}")
    rel = entry["file"]
    if not isinstance(rel, str) or not rel or Path(rel).is_absolute() or ".." in Path(rel).parts:
        raise DatasetError(
            f"{meta_file}: arrays.{name}.file = {rel!r} must be a relative path inside the "
            f"dataset directory; {REGENERATE}"
        )
    file = path / rel
    if not file.resolve().is_relative_to(path.resolve()):
        raise DatasetError(f"{file}: (key {name!r}) links outside the dataset directory {path}")
    return file


def check_arrays(path: Path, meta: dict, checksums: bool = True) -> None:
    """Every expected key is listed, has the right shape / dtype and an intact file."""
    listed = meta["arrays"]
    expected = expected_arrays(meta["n_transitions"], meta["obs_dim"], meta["act_dim"])
    itemsize = {key_name(f.key): f.dtype.itemsize for f in FIELDS}
    for name, (shape, dtype) in expected.items():
        if name not in listed:
            raise DatasetError(f"{path / METADATA_FILE}: key {name!r} is missing; {REGENERATE}")
        entry = listed[name]
        file = _array_file(path, name, entry)
        if entry["shape"] != shape or entry["dtype"] != dtype:
            raise DatasetError(
                f"{file}: key {name!r} has shape {entry['shape']} and dtype {entry['dtype']}, "
                f"expected shape {shape} and dtype {dtype}; {REGENERATE}"
            )
        nbytes = math.prod(shape) * itemsize[name]
        if entry["nbytes"] != nbytes:
            raise DatasetError(
                f"{file}: metadata.json records nbytes {entry['nbytes']!r} for key {name!r}, but "
                f"shape {shape} of {dtype} is {nbytes} bytes; {REGENERATE}"
            )
        if not file.is_file():
            raise DatasetError(f"{file}: missing (key {name!r}); {REGENERATE}")
        size = file.stat().st_size
        if size != nbytes:
            raise DatasetError(
                f"{file}: {size} bytes, expected {nbytes} (truncated or interrupted write, or "
                f"edited metadata.json?) for shape {shape}; {REGENERATE}"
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
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise DatasetError(f"{meta_file}: unreadable or without {leaf!r} ({err!r})") from None
    if not isinstance(entry, dict):
        raise DatasetError(f"{meta_file}: {leaf!r} is not a JSON object; {REGENERATE}")
    if entry.get("shape") != shape or entry.get("dtype") != f"torch.{dtype}":
        raise DatasetError(
            f"{meta_file}: {leaf!r} is recorded with shape {entry.get('shape')} and dtype "
            f"{entry.get('dtype')}, but metadata.json says {shape} {dtype}; {REGENERATE}"
        )


def actions_outside(
    action: torch.Tensor, low: Sequence[float] | torch.Tensor, high: Sequence[float] | torch.Tensor
) -> str | None:
    """Why ``action`` [N, act_dim] is not within ``[low, high]`` in every dimension
    (``ACTION_SLACK`` of slack), or ``None``: a min / max over the rows, cheap on every open."""
    low, high = (torch.as_tensor(b, dtype=torch.float64) for b in (low, high))
    smallest, largest = action.amin(0).double(), action.amax(0).double()
    if bool((smallest >= low - ACTION_SLACK).all() and (largest <= high + ACTION_SLACK).all()):
        return None
    a = action.double()
    row = _first(((a < low - ACTION_SLACK) | (a > high + ACTION_SLACK)).any(-1))

    def rounded(x: torch.Tensor) -> list[float]:
        return [round(v, 4) for v in x.tolist()]

    return (
        f"actions from {rounded(smallest)} to {rounded(largest)} (per dimension) leave the "
        f"bounds {rounded(low)} to {rounded(high)} (first at row {row})"
    )


def check_contents(path: Path, data: TensorDictBase, meta: dict) -> None:
    """Finite floats; actions within the recorded bounds and rewards in the recorded range;
    episodes contiguous, steps 0..L-1, done exactly on each last step."""
    arrays = meta["arrays"]

    def fail(name: str, problem: str) -> DatasetError:
        return DatasetError(f"{path / arrays[name]['file']}: {problem}; {REGENERATE}")

    for field in FIELDS:
        if field.dtype.is_floating_point:
            bad = ~torch.isfinite(data.get(field.key))
            if bool(bad.any()):
                row = int(bad.reshape(len(data), -1).any(-1).nonzero()[0])
                raise fail(key_name(field.key), f"NaN or inf (first at row {row})")
    norm = meta["normalization"]
    problem = actions_outside(data.get("action"), norm["action_low"], norm["action_high"])
    if problem:
        bounds = f"normalization.action_low / action_high of {METADATA_FILE}"
        raise fail("action", f"{problem}, the {bounds}")
    reward = data.get(("next", "reward"))
    if float(reward.min()) < norm["reward_min"] or float(reward.max()) > norm["reward_max"]:
        raise fail(
            "next/reward",
            f"rewards in [{float(reward.min())}, {float(reward.max())}] lie outside the range "
            f"[{norm['reward_min']}, {norm['reward_max']}] recorded in {METADATA_FILE}",
        )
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


def not_a_dataset(path: Path) -> str | None:
    """Why ``path`` is not one of our dataset directories, or ``None`` if it is one.

    Only the identity is checked (our ``metadata.json`` format, no file or directory that a
    dataset does not have), not the integrity: a damaged dataset is still ours to replace.
    """
    if path.is_symlink() or not path.is_dir():
        return "a symbolic link" if path.is_symlink() else "not a directory"
    try:
        meta = json.loads((path / METADATA_FILE).read_text())
    except (OSError, ValueError):
        return f"no readable {METADATA_FILE}"
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        return f"its {METADATA_FILE} is not of format {FORMAT!r}"
    for entry in sorted(_entries(path)):
        name = entry.relative_to(path).as_posix()
        ours = name in DATASET_DIRS if entry.is_dir() else name in DATASET_FILES
        if entry.is_symlink() or not ours:
            return f"it holds {entry}, which is not a dataset file"
    return None


def _entries(path: Path) -> Iterator[Path]:
    """Everything in ``path`` and in its dataset subdirectories (links are not followed)."""
    for entry in path.iterdir():
        yield entry
        if entry.name in DATASET_DIRS and entry.is_dir() and not entry.is_symlink():
            yield from entry.iterdir()


def _first(mask: torch.Tensor) -> int:
    return int(mask.nonzero()[0])
