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
bootstrapped time limits (:func:`upgrade_state`); configs of the layout before
``algo.penalty`` are read in today's (:func:`~disa_iql.train.config.upgrade_config`).

Every checkpoint has a SHA-256 sidecar (``latest.pt.sha256``, ``sha256sum`` format), checked on
every load: a mismatch or an unreadable file is a :class:`CheckpointError` naming the file.
Files of older versions without a sidecar load unverified (with a one-time warning). The last
two checkpoints are kept: a save renames an intact ``latest.pt`` (and its sidecar) to
``previous.pt``, then renames the new file, written and fsynced under a name of its own, over
``latest.pt``; at every instant one of the two verifies, and :func:`load_resumable` falls back
to ``previous.pt`` when ``latest.pt`` does not.
"""

from __future__ import annotations

import hashlib
import io
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from disa_iql.algorithms import Algorithm, make_algorithm
from disa_iql.data.normalize import NormStats
from disa_iql.data.preprocess import Preprocess, observation_norm
from disa_iql.errors import CheckpointError
from disa_iql.policy import UnitActionPolicy
from disa_iql.runinfo import replace_atomically, temporary_path
from disa_iql.train.config import dataset_identity, upgrade_config

FORMAT = "disa-iql-train-v2"
V1_FORMAT = "disa-iql-train-v1"
LATEST = "latest.pt"
PREVIOUS = "previous.pt"  # the checkpoint before latest.pt, kept for a corrupted latest.pt
CHECKSUM_SUFFIX = ".sha256"
#: keys every training checkpoint holds
KEYS = frozenset({"format", "step", "meta", "loss", "optimizer", "rng", "metrics"})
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
    #: the trained-on data (:func:`~disa_iql.train.config.dataset_identity`); None: unknown
    #: (a checkpoint from before runs recorded it)
    dataset: dict[str, Any] | None = None

    @classmethod
    def from_dataset(cls, config: dict[str, Any], dataset: Any) -> RunMeta:
        """The metadata of a run of ``config`` on ``dataset`` (an ``OfflineDataset``)."""
        m, s = dataset.metadata, dataset.stats
        return cls(
            config,
            m["obs_dim"],
            m["act_dim"],
            s.action_low,
            s.action_high,
            s.obs_mean,
            s.obs_std,
            dataset_identity(m),
        )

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


def checksum_path(path: Path) -> Path:
    """The SHA-256 sidecar of a checkpoint: ``<path>.sha256``."""
    return path.with_name(path.name + CHECKSUM_SUFFIX)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _expected_sha256(path: Path) -> str | None:
    """The digest recorded in ``path``'s sidecar (``None``: no sidecar, an older checkpoint)."""
    try:
        text = checksum_path(path).read_bytes().decode(errors="replace")
    except FileNotFoundError:
        return None
    return (text.split() or [""])[0]


def _write_fsynced(path: Path, data: bytes) -> None:
    with path.open("wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:  # not supported by every file system
        pass
    finally:
        os.close(fd)


def _intact(path: Path) -> bool:
    """Whether ``path`` exists and matches its sidecar (or has none: an older checkpoint)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return False
    expected = _expected_sha256(path)
    return expected is None or expected == _sha256(data)


def _rotate(path: Path) -> None:
    """Rename an intact ``path`` and its sidecar to ``previous.pt`` beside it (a damaged one
    is left to be overwritten: ``previous.pt`` then stays the last good checkpoint)."""
    if not _intact(path):
        return
    previous = path.with_name(PREVIOUS)
    digest = _expected_sha256(path)
    if digest is None:
        checksum_path(previous).unlink(missing_ok=True)
    else:  # previous.pt mismatches its sidecar until the rename below; latest.pt verifies
        sidecar = f"{digest}  {PREVIOUS}\n".encode()
        replace_atomically(checksum_path(previous), lambda tmp: _write_fsynced(tmp, sidecar))
    os.replace(path, previous)


def save_checkpoint(
    path: Path,
    algo: Algorithm,
    meta: RunMeta,
    step: int,
    metrics: list[dict[str, Any]],
    sampler: torch.Generator,
) -> Path:
    """Write the training state after ``step`` gradient steps to ``path`` (with its SHA-256
    sidecar) atomically, keeping the checkpoint it replaces as ``previous.pt``."""
    state = {
        "format": FORMAT,
        "step": step,
        "meta": vars(meta),
        "loss": _to_cpu(algo.loss.state_dict()),
        "optimizer": _to_cpu(algo.optimizer.state_dict()),
        "rng": _to_cpu(rng_state(sampler)),
        "metrics": metrics,
    }
    buffer = io.BytesIO()
    torch.save(state, buffer)
    data = buffer.getvalue()
    path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint_tmp, checksum_tmp = temporary_path(path), temporary_path(checksum_path(path))
    try:
        _write_fsynced(checkpoint_tmp, data)
        _write_fsynced(checksum_tmp, f"{_sha256(data)}  {path.name}\n".encode())
        _rotate(path)
        os.replace(checkpoint_tmp, path)  # previous.pt verifies until the sidecar follows
        os.replace(checksum_tmp, checksum_path(path))
    finally:
        checkpoint_tmp.unlink(missing_ok=True)
        checksum_tmp.unlink(missing_ok=True)
    _fsync_dir(path.parent)
    return path


_UNVERIFIED: set[Path] = set()  # checkpoints without sidecar already reported


def _fix(path: Path) -> str:
    """What to do about a damaged checkpoint ``path``."""
    if path.name == LATEST:
        return f"use {PREVIOUS} beside it (training falls back to it by itself) or retrain"
    return "retrain the run (or delete the file)"


def _verified_bytes(path: Path) -> bytes:
    """The bytes of ``path`` once they match its sidecar; a CheckpointError otherwise."""
    for attempt in range(2):
        try:
            data = path.read_bytes()
        except (FileNotFoundError, IsADirectoryError):
            raise CheckpointError(
                f"no checkpoint at {path}; pass a run's checkpoints/{LATEST} (written during "
                "training)"
            ) from None
        except OSError as error:
            raise CheckpointError(f"cannot read {path}: {error.strerror}") from None
        expected = _expected_sha256(path)
        if expected is None:
            if path.resolve() not in _UNVERIFIED:
                _UNVERIFIED.add(path.resolve())
                print(
                    f"warning: {path} has no {checksum_path(path).name} (written before "
                    "checkpoint checksums): loaded unverified",
                    file=sys.stderr,
                )
            return data
        if expected == _sha256(data):
            return data
        if attempt == 0:  # a training run may be between renaming the file and its sidecar
            time.sleep(0.2)
    raise CheckpointError(
        f"{path} is corrupted: its SHA-256 {_sha256(data)[:16]}... does not match "
        f"{checksum_path(path).name} ({expected[:16]}...); {_fix(path)}"
    )


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint safely (``weights_only=True``, tensors on the CPU) after checking its
    SHA-256; a missing, corrupted, unreadable or foreign file is a :class:`CheckpointError`."""
    path = Path(path)
    data = _verified_bytes(path)
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as error:  # truncated, empty, garbage, not weights-only: any parse error
        reason = (str(error).strip().splitlines() or [""])[0][:120]
        raise CheckpointError(
            f"{path} is not a readable checkpoint ({type(error).__name__}: {reason}); {_fix(path)}"
        ) from error
    if not isinstance(state, dict) or state.get("format") not in (FORMAT, V1_FORMAT):
        raise CheckpointError(
            f"{path} is not a training checkpoint (expected format {FORMAT!r}); pass a run's "
            f"checkpoints/{LATEST}"
        )
    if missing := sorted(KEYS - state.keys()):
        raise CheckpointError(f"{path} is incomplete (no {', '.join(missing)}); retrain it")
    return upgraded(upgrade_state(state))


def checkpoints_in(directory: Path) -> list[Path]:
    """The checkpoints present in a run's ``checkpoints/`` directory, newest first."""
    return [p for p in (directory / LATEST, directory / PREVIOUS) if p.exists()]


def load_resumable(directory: Path) -> tuple[dict[str, Any], Path] | None:
    """The newest checkpoint of ``directory`` that loads and verifies, and its path: ``latest.pt``,
    else ``previous.pt`` with a warning naming the bad or missing ``latest.pt``; ``None`` when
    there is no checkpoint; a CheckpointError when none of them loads."""
    found, errors = checkpoints_in(directory), []
    for path in found:
        try:
            state = load_checkpoint(path)
        except CheckpointError as error:
            print(f"warning: {error}", file=sys.stderr, flush=True)
            errors.append(str(error))
            continue
        if path.name != LATEST:
            bad = "damaged" if errors else "missing (an interrupted checkpoint write)"
            print(
                f"warning: resuming from {path} (step {state['step']}), not from "
                f"{directory / LATEST}: {bad}",
                file=sys.stderr,
                flush=True,
            )
        return state, path
    if errors:
        raise CheckpointError(
            f"no usable checkpoint in {directory} ({'; '.join(errors)}); delete {directory} "
            "to retrain from step 0"
        )
    return None


def upgrade_state(state: dict[str, Any]) -> dict[str, Any]:
    """A v1 checkpoint's state as v2: its config gets the head and preprocessing it was
    trained with (``V1_HEAD``, ``V1_PREPROCESS``); v2 states are returned unchanged."""
    if state["format"] == FORMAT:
        return state
    config = state["meta"]["config"]
    config["algo"].setdefault("policy_head", V1_HEAD)
    config.setdefault("preprocess", dict(V1_PREPROCESS))
    return {**state, "format": FORMAT}


def upgraded(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` with its config in today's layout (:func:`upgrade_config`: the penalty in
    ``algo``); the saved weights are unchanged."""
    meta = {**state["meta"], "config": upgrade_config(state["meta"]["config"])}
    return {**state, "meta": meta}


def build_algorithm(meta: RunMeta, device: torch.device) -> Algorithm:
    """The run's algorithm with fresh weights, every tensor created on ``device``."""
    with torch.device(device):
        return make_algorithm(meta.config["algo"], meta.obs_dim, meta.act_dim)


def load_weights(algo: Algorithm, state: dict[str, Any], path: Path, optimizer: bool) -> None:
    """Load the loss module's weights of ``state`` (read from ``path``) into ``algo`` (and
    its optimiser state); a CheckpointError when they do not fit the networks its config
    builds (an edited or foreign checkpoint)."""
    try:
        algo.loss.load_state_dict(state["loss"])
        if optimizer:
            algo.optimizer.load_state_dict(state["optimizer"])
    except (RuntimeError, ValueError, KeyError) as error:
        lines = str(error).strip().splitlines() or [type(error).__name__]
        detail = next((x.strip() for x in lines[1:] if x.strip()), lines[0])[:160]
        algo_cfg = state["meta"]["config"]["algo"]
        raise CheckpointError(
            f"{path} holds weights that do not fit the networks of its config (algo="
            f"{algo_cfg['name']}, hidden_sizes={algo_cfg.get('hidden_sizes')}: {detail}); the "
            "file was edited or is of another run: retrain, or use this run's own checkpoint"
        ) from None


def restore(algo: Algorithm, state: dict[str, Any], sampler: torch.Generator, path: Path) -> None:
    """Load weights, optimiser and RNG states of ``state`` (read from ``path``) into a
    freshly built run."""
    load_weights(algo, state, path, optimizer=True)
    set_rng_state(state["rng"], sampler)


def env_policy(algo: Algorithm, meta: RunMeta, device: torch.device) -> UnitActionPolicy:
    """Deterministic policy on raw env observations writing ``action`` in env units: the
    run's observation standardisation, then the actor (in [-1, 1]), then the action map."""
    low = torch.tensor(meta.action_low, device=device)
    high = torch.tensor(meta.action_high, device=device)
    transform = meta.observation_transform()
    return UnitActionPolicy(
        algo.actor,
        low,
        high,
        deterministic=True,
        observation_transform=None if transform is None else transform.to(device),
    )


def load_policy(path: str | Path, device: torch.device) -> tuple[UnitActionPolicy, RunMeta, int]:
    """Evaluation policy of a checkpoint, its run metadata and its training step."""
    state = load_checkpoint(path)
    meta = RunMeta(**state["meta"])
    algo = build_algorithm(meta, device)
    load_weights(algo, state, Path(path), optimizer=False)
    return env_policy(algo, meta, device), meta, int(state["step"])
