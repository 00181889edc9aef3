"""Behaviour-policy checkpoints: actor weights (``policy.pt``) + ``policy.json``, no pickle.

Weights are loaded with ``torch.load(weights_only=True)``; the architecture comes from the
JSON file, so loading never executes code from the checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from disa_iql.errors import CheckpointError
from disa_iql.networks import NetworkConfig, make_actor
from disa_iql.policy import UnitActionPolicy
from envs.factory import action_bounds

FORMAT = "disa-iql-behavior-v1"
WEIGHTS, META = "policy.pt", "policy.json"


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_policy(directory: str | Path, actor: nn.Module, meta: dict[str, Any]) -> Path:
    """Write ``policy.pt`` then ``policy.json`` (with the weights' SHA-256) into ``directory``.

    Each file is replaced atomically; a crash between the two leaves a pair whose hashes
    disagree, which :func:`load_behavior_policy` refuses.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    _atomic_write(directory / WEIGHTS, lambda p: torch.save(state, p))
    meta = {"format": FORMAT, **meta, "weights_sha256": checkpoint_sha256(directory)}
    _atomic_write(directory / META, lambda p: p.write_text(json.dumps(meta, indent=2)))
    return directory


def checkpoint_sha256(directory: str | Path) -> str:
    """SHA-256 of the weights file (identifies the behaviour policy in dataset metadata)."""
    return hashlib.sha256((Path(directory) / WEIGHTS).read_bytes()).hexdigest()


def load_behavior_policy(
    directory: str | Path, device: torch.device | str = "cpu", deterministic: bool = True
) -> tuple[UnitActionPolicy, dict[str, Any]]:
    """Load a behaviour checkpoint as a policy ``td -> td`` with ``action`` in env units."""
    directory = Path(directory)
    meta_path, weights_path = directory / META, directory / WEIGHTS
    for path in (meta_path, weights_path):
        if not path.exists():
            raise CheckpointError(
                f"behaviour checkpoint file {path} is missing; train one with `make behavior`"
            )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"{meta_path} is not valid JSON ({error}); re-export it") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{meta_path} holds no JSON object; re-export the checkpoint")
    if meta.get("format") != FORMAT:
        raise CheckpointError(
            f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}; point "
            "behavior.checkpoint at a directory written by `make behavior`"
        )
    if meta.get("weights_sha256") != checkpoint_sha256(directory):
        raise CheckpointError(
            f"{weights_path} does not match the weights_sha256 in {meta_path} (an interrupted "
            "or mixed-up write); re-export the checkpoint"
        )
    net = NetworkConfig(hidden_sizes=tuple(meta["hidden_sizes"]), scale_lb=meta["scale_lb"])
    actor = make_actor(meta["obs_dim"], meta["act_dim"], net)
    actor.load_state_dict(torch.load(weights_path, map_location="cpu", weights_only=True))
    actor = actor.to(device).eval()
    low, high = action_bounds(meta["env"].get("action_mode", "paper"))
    policy = UnitActionPolicy(actor, low.to(device), high.to(device), deterministic=deterministic)
    return policy, meta
