"""The behaviour run's training state (``run_dir/state/``), saved at every evaluation so that
``python -m disa_iql.behavior`` continues a stopped or killed run.

``state/`` holds

- ``training.pt``: tensors only (``torch.load(weights_only=True)``, no pickle): the SAC loss
  module's state (actor, twin critics, target critics, ``log_alpha``), the Adam state, the
  torch RNG, the env's goal generator and the id of the episode running in each env;
- ``forward/``, ``backward/``: the filled rows of the two replay buffers' storages, in storage
  order, as tensordict memmaps (JSON metadata and raw arrays, ``TensorDict.load_memmap``; the
  TorchRL ``ReplayBuffer.dumps`` format is not used: it pickles its prefetch queue), with
  each buffer's writer cursor in ``state.json`` (an empty buffer has no directory);
- ``state.json``, written last: the format, counters (env and gradient steps, next
  evaluation, best success, last evaluation's success, medium step, BER counters, wall time),
  the metric rows so far, the config and the SHA-256 of every other file.

A save writes a temporary sibling ``state.<pid>-<hex>.tmp/``, then renames ``state/`` to
``state.previous/``, the temporary to ``state/`` and removes ``state.previous/``: at every
instant one of ``state/`` and ``state.previous/`` is complete, and :func:`load_state` falls
back to ``state.previous/`` when ``state/`` is missing or fails its hashes. Temporaries of
killed runs are removed by :func:`remove_stale_temporaries` when the next run starts.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import sys
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from disa_iql.errors import CheckpointError, ConfigError
from disa_iql.runinfo import temporary_path
from disa_iql.signals import process_alive

FORMAT = "disa-iql-behavior-state-v1"
STATE, PREVIOUS = "state", "state.previous"
TENSORS, MANIFEST = "training.pt", "state.json"
#: a save's temporary directory (:func:`disa_iql.runinfo.temporary_path`)
TEMPORARY = re.compile(rf"{STATE}\.(?P<pid>\d+)-[0-9a-f]{{8}}\.tmp")
#: config keys that may change when a run is resumed: budgets and stopping rules; every other
#: key (and the seed) must equal the state's. ``time_budget_min`` is the run's training time
#: over all its sessions (the time between sessions does not count).
RESUME_KEYS = (
    "behavior.total_env_steps",
    "behavior.time_budget_min",
    "behavior.stop_at_success",
    "behavior.stop_at_medium",
)


def _flatten(data: dict[str, Any], prefix: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out |= _flatten(value, f"{prefix}{key}.")
        else:
            out[f"{prefix}{key}"] = value
    return out


def run_config(cfg: Any, seed: int) -> dict[str, Any]:
    """The run's config as flat ``behavior.<key>`` entries (JSON values) and ``seed``."""
    flat = _flatten(dataclasses.asdict(cfg), "behavior.") | {"seed": seed}
    return json.loads(json.dumps(flat))


def config_changes(saved: dict[str, Any], now: dict[str, Any]) -> str:
    """``key: saved -> now`` for every key outside :data:`RESUME_KEYS` that differs."""
    keys = sorted((saved.keys() | now.keys()) - set(RESUME_KEYS))
    return ", ".join(
        f"{k}: {saved.get(k)!r} -> {now.get(k)!r}" for k in keys if saved.get(k) != now.get(k)
    )


def check_config(state: dict[str, Any], path: Path, config: dict[str, Any]) -> None:
    """Refuse the state at ``path`` when it was made with another config than ``config``."""
    if diff := config_changes(state["config"], config):
        raise ConfigError(
            f"{path} holds the training state of a different config ({diff}); choose a new "
            "run directory (hydra.run.dir=...) or pass resume=false to train from env step 0 "
            "(the state is replaced)"
        )


def check_run_dir(run_dir: Path, config: dict[str, Any]) -> None:
    """:func:`check_config` on the manifest of ``run_dir``'s state alone (no hashes, no
    tensors): the app's check before it writes ``config.json``. An unreadable manifest passes
    (:func:`load_state` reports it)."""
    for path in (run_dir / STATE, run_dir / PREVIOUS):
        try:
            manifest = json.loads((path / MANIFEST).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(manifest, dict) and isinstance(manifest.get("config"), dict):
            check_config(manifest, path, config)
            return


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _hashes(directory: Path) -> dict[str, str]:
    """SHA-256 of every file under ``directory`` except the manifest."""
    return {
        str(p.relative_to(directory)): _sha256(p)
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != MANIFEST
    }


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # not supported by every file system
        pass
    finally:
        os.close(fd)


def buffer_rows(buffer: TensorDictReplayBuffer) -> TensorDict | None:
    """The filled rows of ``buffer``'s storage in storage order (None when empty)."""
    n = len(buffer)
    return buffer.storage.get(slice(0, n)).to_tensordict() if n else None


def save_state(
    run_dir: Path,
    tensors: dict[str, Any],
    buffers: dict[str, TensorDictReplayBuffer],
    info: dict[str, Any],
) -> Path:
    """Write ``tensors`` (``training.pt``), ``buffers`` (by name) and ``info`` (JSON:
    counters, metric rows, ``config``) to ``run_dir/state/`` atomically (module docstring)."""
    run_dir = Path(run_dir)
    target, previous = run_dir / STATE, run_dir / PREVIOUS
    tmp = temporary_path(target)
    tmp.mkdir(parents=True)
    try:
        torch.save(tensors, tmp / TENSORS)
        layout = {}
        for name, buffer in buffers.items():
            rows = buffer_rows(buffer)
            if rows is not None:
                rows.memmap(tmp / name)
            layout[name] = {"rows": len(buffer), "writer": buffer.writer.state_dict()}
        for path in tmp.rglob("*"):
            if path.is_file():
                _fsync(path)
        manifest = {"format": FORMAT, **info, "buffers": layout, "sha256": _hashes(tmp)}
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
        _fsync(tmp / MANIFEST)
        _fsync(tmp)
        if target.exists():
            shutil.rmtree(previous, ignore_errors=True)
            os.replace(target, previous)  # state.previous/ is complete until the next rename
        os.replace(tmp, target)
        shutil.rmtree(previous, ignore_errors=True)
        _fsync(run_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target


def _read(path: Path) -> dict[str, Any]:
    """The state in ``path`` (a ``state/`` directory), every file checked against its hash."""
    manifest_path = path / MANIFEST
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{manifest_path} is missing (an incomplete state)") from None
    except ValueError as error:
        raise CheckpointError(f"{manifest_path} is not valid JSON ({error})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(f"{manifest_path} is not a behaviour training state ({FORMAT})")
    found = _hashes(path)
    if bad := sorted(k for k, v in manifest["sha256"].items() if found.get(k) != v):
        what = "missing or does not match its SHA-256" if len(bad) == 1 else "missing or damaged"
        raise CheckpointError(f"{path}: {', '.join(bad[:3])} {what} in {MANIFEST}")
    try:
        tensors = torch.load(path / TENSORS, map_location="cpu", weights_only=True)
    except Exception as error:  # a file that is not weights-only or unreadable
        reason = (str(error).strip().splitlines() or [""])[0][:120]
        raise CheckpointError(f"{path / TENSORS} is not readable ({reason})") from None
    rows = {}
    for name, layout in manifest["buffers"].items():
        rows[name] = TensorDict.load_memmap(path / name).to_tensordict() if layout["rows"] else None
    return {**manifest, "tensors": tensors, "rows": rows}


def load_state(run_dir: Path) -> tuple[dict[str, Any], Path] | None:
    """The newest complete state of ``run_dir`` and its path: ``state/``, else
    ``state.previous/`` (a save interrupted between its renames) with a warning; None when
    there is none; a CheckpointError when neither loads."""
    errors = []
    for path in (run_dir / STATE, run_dir / PREVIOUS):
        if not path.exists():
            continue
        try:
            state = _read(path)
        except CheckpointError as error:
            print(f"warning: {error}", file=sys.stderr, flush=True)
            errors.append(str(error))
            continue
        if path.name == PREVIOUS:
            why = "damaged" if errors else "missing (a save interrupted between its renames)"
            print(
                f"warning: resuming from {path} (env step {state['env_steps']}): "
                f"{run_dir / STATE} is {why}",
                file=sys.stderr,
                flush=True,
            )
        return state, path
    if errors:
        raise CheckpointError(
            f"no usable training state in {run_dir} ({'; '.join(errors)}); pass resume=false "
            f"to train from env step 0, or delete {run_dir / STATE}"
        )
    return None


def remove_state(run_dir: Path) -> bool:
    """Remove ``state/`` and ``state.previous/`` of ``run_dir`` (a run started again);
    whether there was one."""
    paths = [run_dir / name for name in (STATE, PREVIOUS) if (run_dir / name).exists()]
    for path in paths:
        shutil.rmtree(path)
    return bool(paths)


def remove_stale_temporaries(run_dir: Path) -> list[Path]:
    """Remove the ``state.<pid>-<hex>.tmp/`` directories (:func:`save_state`) that killed
    runs left: their pid runs no more on this host. The removed paths."""
    removed = []
    for path in sorted(run_dir.glob(f"{STATE}.*.tmp")) if run_dir.is_dir() else ():
        match = TEMPORARY.fullmatch(path.name)
        if match and path.is_dir() and not process_alive(int(match["pid"])):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def restore_buffer(buffer: TensorDictReplayBuffer, rows: TensorDict | None, writer: dict) -> None:
    """Fill an empty ``buffer`` with the storage ``rows`` saved by :func:`save_state` and set
    its writer's cursor: the storage is then the saved one, row for row."""
    if rows is not None:
        buffer.extend(rows)
    buffer.writer.load_state_dict(writer)
