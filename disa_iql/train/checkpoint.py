"""Training checkpoints: one weights-only file, written atomically, with every RNG state.

A checkpoint (``<run dir>/checkpoints/latest.pt``) is a dict of tensors, numbers, strings,
lists and dicts only, so it loads with ``torch.load(weights_only=True)`` (no pickle, no code
execution). It holds the loss module's state (networks, target networks, DiSA's
``schedule_step``, CQL's ``log_alpha``), the optimiser state, the torch CPU (and CUDA) RNG,
the replay-buffer sampler's generator, the step counter, the metric rows so far, and the
resolved config, action bounds, observation statistics and dimensions needed to rebuild the
evaluation policy (head and observation standardisation included).

Checkpoints of format ``disa-iql-train-v1`` (before policy heads and preprocessing choices)
load as what they were: a ``tanh_normal`` actor on raw observations, min-max rewards and
bootstrapped time limits (:func:`upgrade_state`).

It is written to ``latest.pt.tmp``, flushed to disk and renamed over ``latest.pt``: a crash
mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from disa_iql.algorithms import Algorithm, make_algorithm
from disa_iql.behavior.checkpoint import UnitActionPolicy
from disa_iql.data.normalize import NormStats
from disa_iql.data.preprocess import Preprocess, observation_norm

FORMAT = "disa-iql-train-v2"
V1_FORMAT = "disa-iql-train-v1"
LATEST = "latest.pt"
#: what v1 checkpoints were trained with (the project's choices before policy heads)
V1_PREPROCESS = {"observation": "raw", "reward": "minmax", "time_limit": "truncation"}
V1_HEAD = "tanh_normal"


@dataclass
class RunMeta:
    """What rebuilds a run's networks and evaluation policy without the dataset: config, env
    action bounds and the dataset's observation statistics."""

    config: dict[str, Any]  # resolved train config
    obs_dim: int
    act_dim: int
    action_low: list[float]  # env units
    action_high: list[float]
    obs_mean: list[float] | None = None  # [obs_dim], needed with preprocess.observation=standardize
    obs_std: list[float] | None = None

    @classmethod
    def from_dataset(cls, config: dict[str, Any], dataset: Any) -> RunMeta:
        """The metadata of a run of ``config`` on ``dataset`` (an ``OfflineDataset``)."""
        m, s = dataset.metadata, dataset.stats
        return cls(config, m["obs_dim"], m["act_dim"], s.action_low, s.action_high,
                   s.obs_mean, s.obs_std)  # fmt: skip

    @property
    def preprocess(self) -> Preprocess:
        return Preprocess.from_config(self.config["preprocess"])

    def observation_transform(self):
        """The evaluation policy's observation transform (``None`` for raw observations)."""
        if self.preprocess.observation == "raw":
            return None
        if self.obs_mean is None or self.obs_std is None:
            raise ValueError(
                "the run standardises observations (preprocess.observation=standardize) but "
                "its metadata holds no obs_mean/obs_std: the checkpoint is incomplete; "
                "retrain it"
            )
        stats = NormStats([], [], 0.0, 0.0, list(self.obs_mean), list(self.obs_std))
        return observation_norm(stats)


def rng_state(sampler: torch.Generator) -> dict[str, torch.Tensor]:
    """Torch CPU / CUDA RNG states and the replay-buffer sampler's generator state."""
    state = {"torch": torch.get_rng_state(), "sampler": sampler.get_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state()
    return state


def set_rng_state(state: dict[str, torch.Tensor], sampler: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    sampler.set_state(state["sampler"])
    if "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"])


def _to_cpu(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu().clone()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


def save_checkpoint(
    path: Path,
    algo: Algorithm,
    meta: RunMeta,
    step: int,
    metrics: list[dict[str, Any]],
    sampler: torch.Generator,
) -> Path:
    """Write the training state after ``step`` gradient steps to ``path`` atomically."""
    state = {
        "format": FORMAT,
        "step": step,
        "meta": vars(meta),
        "loss": _to_cpu(algo.loss.state_dict()),
        "optimizer": _to_cpu(algo.optimizer.state_dict()),
        "rng": _to_cpu(rng_state(sampler)),
        "metrics": metrics,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as f:
        torch.save(state, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint safely (``weights_only=True``, tensors on the CPU)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no checkpoint at {path}; pass a run's checkpoints/{LATEST} (written during training)"
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") not in (FORMAT, V1_FORMAT):
        raise ValueError(f"{path} is not a training checkpoint (expected format {FORMAT!r})")
    return upgrade_state(state)


def upgrade_state(state: dict[str, Any]) -> dict[str, Any]:
    """A v1 checkpoint's state as v2: its config gets the head and preprocessing it was
    trained with (``V1_HEAD``, ``V1_PREPROCESS``); v2 states are returned unchanged."""
    if state["format"] == FORMAT:
        return state
    config = state["meta"]["config"]
    config["algo"].setdefault("policy_head", V1_HEAD)
    config.setdefault("preprocess", dict(V1_PREPROCESS))
    return {**state, "format": FORMAT}


def build_algorithm(meta: RunMeta, device: torch.device) -> Algorithm:
    """The run's algorithm with fresh weights, every tensor created on ``device``."""
    cfg = meta.config
    with torch.device(device):
        return make_algorithm(cfg["algo"], meta.obs_dim, meta.act_dim, cfg["penalty"])


def restore(algo: Algorithm, state: dict[str, Any], sampler: torch.Generator) -> None:
    """Load weights, optimiser and RNG states of ``state`` into a freshly built run."""
    algo.loss.load_state_dict(state["loss"])
    algo.optimizer.load_state_dict(state["optimizer"])
    set_rng_state(state["rng"], sampler)


def env_policy(algo: Algorithm, meta: RunMeta, device: torch.device) -> UnitActionPolicy:
    """Deterministic policy on raw env observations writing ``action`` in env units: the
    run's observation standardisation, then the actor (in [-1, 1]), then the action map."""
    low = torch.tensor(meta.action_low, device=device)
    high = torch.tensor(meta.action_high, device=device)
    transform = meta.observation_transform()
    return UnitActionPolicy(
        algo.policy.actor, low, high, deterministic=True,
        observation_transform=None if transform is None else transform.to(device),
    )  # fmt: skip


def load_policy(path: str | Path, device: torch.device) -> tuple[UnitActionPolicy, RunMeta, int]:
    """Evaluation policy of a checkpoint, its run metadata and its training step."""
    state = load_checkpoint(path)
    meta = RunMeta(**state["meta"])
    algo = build_algorithm(meta, device)
    algo.loss.load_state_dict(state["loss"])
    return env_policy(algo, meta, device), meta, int(state["step"])
