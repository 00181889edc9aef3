"""The behaviour run's replay of real env transitions, saved at a checkpoint (D4RL's
medium-replay source).

The forward buffer of ``disa_iql.behavior.sac`` holds, besides what SAC samples, each
transition's goal, episode id and step, so that its complete episodes can be written out in
the dataset layout's keys (docs/design.md section 4.3). The back-stepped (BER) transitions are
synthetic and live in another buffer: they are never part of the replay.

On disk: ``replay/`` is a tensordict memmap (``TensorDict.load_memmap``; JSON metadata and raw
arrays, no pickle) and ``replay.json`` records its rows, episodes, the env step it was taken at
and the SHA-256 of every array file. ``disa_iql.data`` turns it into datasets.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer

from disa_iql.errors import CheckpointError
from envs.action_scaling import unit_to_action

FORMAT = "disa-iql-behavior-replay-v1"
ARRAYS, MANIFEST = "replay", "replay.json"


def complete_episodes(rows: TensorDictBase) -> TensorDict:
    """The rows [N] (time order, several envs interleaved) of the episodes that ended, each
    episode contiguous and in step order, episode ids renumbered 0.. in order of their start."""
    episode = rows.get("episode")
    ended = episode[rows.get(("next", "done"))[:, 0]]
    keep = torch.isin(episode, ended)
    rows = rows[keep]
    order = torch.sort(episode[keep], stable=True).indices
    rows = rows[order]
    rows.set("episode", torch.unique(rows.get("episode"), return_inverse=True)[1])
    return rows.to_tensordict()


def _file_hashes(directory: Path) -> dict[str, str]:
    return {
        str(p.relative_to(directory)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(directory.rglob("*.memmap"))
    }


def save_replay(
    directory: str | Path,
    buffer: TensorDictReplayBuffer,
    low: torch.Tensor,
    high: torch.Tensor,
    meta: dict[str, Any],
) -> Path:
    """Write the complete episodes of ``buffer`` (actions in [-1, 1]) to ``directory``.

    Actions are stored in env units (``low``/``high`` [act_dim]), floats as float32. The
    arrays are written to a temporary sibling and renamed into place, then the manifest;
    a crash leaves no manifest, which :func:`load_replay` refuses.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rows = complete_episodes(buffer[: len(buffer)].exclude("index"))
    rows.set("action", unit_to_action(rows.get("action"), low, high))
    rows = rows.apply(lambda x: x.float() if x.is_floating_point() else x)
    (directory / MANIFEST).unlink(missing_ok=True)
    target, tmp = directory / ARRAYS, directory / (ARRAYS + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    rows.memmap(tmp)
    shutil.rmtree(target, ignore_errors=True)
    os.replace(tmp, target)
    manifest = {
        "format": FORMAT,
        **meta,
        "n_transitions": len(rows),
        "n_episodes": int(rows.get("episode").max()) + 1 if len(rows) else 0,
        "sha256": _file_hashes(target),
    }
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return directory


def load_replay(directory: str | Path) -> tuple[TensorDict, dict[str, Any]]:
    """The replay rows [N] and manifest saved by :func:`save_replay`; checks every hash."""
    directory = Path(directory)
    manifest_path = directory / MANIFEST
    if not manifest_path.exists():
        raise CheckpointError(
            f"{manifest_path} is missing: no complete replay at {directory}; train one with "
            "python -m disa_iql.behavior behavior=sac_ber_medium"
        )
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("format") != FORMAT:
        raise CheckpointError(
            f"{manifest_path}: format {manifest.get('format')!r}, expected {FORMAT!r}"
        )
    if manifest["sha256"] != _file_hashes(directory / ARRAYS):
        raise CheckpointError(
            f"the arrays under {directory / ARRAYS} do not match the hashes in {manifest_path} "
            "(a damaged or mixed-up copy); re-export the replay"
        )
    rows = TensorDict.load_memmap(directory / ARRAYS).to_tensordict()
    return rows, manifest
