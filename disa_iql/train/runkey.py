"""A run's identity and its content address.

The identity of a run is its resolved config without the runtime keys (``device``,
``logger``, ...) in today's layout (:func:`~disa_iql.train.config.upgrade_config`); the
training app refuses to continue a run directory of another identity. Its *key* is a short
hash of that identity without the seed and with the dataset paths made portable (relative to
the repository when inside it), so the same training config gets the same run directory
``<store>/<task>/<run tag>-<key>_seed<seed>`` on every machine and in every study
(:func:`run_subdir`; the studies' runner passes it as ``hydra.sweep.subdir=${run_subdir:}``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from disa_iql.algorithms import run_tag
from disa_iql.train.config import RUNTIME_KEYS, apply_experiment_learning_rate, upgrade_config

REPO_ROOT = Path(__file__).resolve().parents[2]
#: the key of ``config.json`` and ``results.json`` holding the dataset's identity
#: (:func:`~disa_iql.train.config.dataset_identity`); the run's config is the rest
DATASET_KEY = "dataset_identity"
#: config keys holding a path of the machine: part of the key relative to the repository
PATH_KEYS = ("data_dir", "task.dataset")


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    flat: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            flat |= flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def identity(config: dict[str, Any]) -> dict[str, Any]:
    """The config keys that define a run (runtime keys such as ``device`` excluded), flat, in
    today's layout (:func:`upgrade_config`: runs recorded before ``algo.penalty`` match)."""
    config = {k: v for k, v in config.items() if k != DATASET_KEY}
    flat = flatten(upgrade_config(config))
    return {k: v for k, v in flat.items() if not any(k.startswith(r) for r in RUNTIME_KEYS)}


def portable_path(path: str) -> str:
    """An absolute ``path`` inside the repository relative to it; others as they are."""
    try:
        return str(Path(path).relative_to(REPO_ROOT))
    except ValueError:
        return path


def run_key(config: dict[str, Any]) -> str:
    """12 hex digits of the sha256 of the run's :func:`identity` without ``seed``, its
    :data:`PATH_KEYS` portable (``config``: resolved, learning rates applied, as in
    ``config.json``)."""
    ident = {k: v for k, v in identity(config).items() if k != "seed"}
    for key in PATH_KEYS:
        if isinstance(ident.get(key), str):
            ident[key] = portable_path(ident[key])
    text = json.dumps(ident, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def run_subdir(config: dict[str, Any]) -> str:
    """``<task>/<run tag>-<key>_seed<seed>`` of a resolved ``config`` (:func:`run_key`)."""
    algo = upgrade_config(config)["algo"]  # (earlier layouts: the penalty beside the algo)
    tag = run_tag(algo["name"], (algo.get("penalty") or {}).get("name"))
    return f"{config['task']['name']}/{tag}-{run_key(config)}_seed{config['seed']}"


def resolved(cfg: DictConfig) -> dict[str, Any]:
    """The training config ``cfg`` (a job's, ``hydra`` left out) as ``config.json`` records
    it: resolved, ``experiment.learning_rate`` applied."""
    job = OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"])
    apply_experiment_learning_rate(job)
    return OmegaConf.to_container(job, resolve=True, enum_to_str=True)


def subdir_resolver(*, _root_: DictConfig) -> str:
    """Resolver ``${run_subdir:}``: :func:`run_subdir` of the job's config."""
    return run_subdir(resolved(_root_))


if not OmegaConf.has_resolver("run_subdir"):
    OmegaConf.register_new_resolver("run_subdir", subdir_resolver)
