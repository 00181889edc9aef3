"""Structured (typed) configs of the training app and the checks run before any work.

``conf/train.yaml`` extends ``train_schema``; the groups ``task``, ``logger`` and
``experiment`` extend ``<group>_schema`` and ``algo``/``penalty`` the schemas of
:mod:`disa_iql.config`. A misspelt key or a wrong type therefore fails at composition.
Importing this module registers the schemas and the ``run_name`` resolver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

import disa_iql.config  # noqa: F401  (registers the algo / penalty schemas)
from disa_iql.errors import ConfigError


class WandbMode(Enum):
    offline = "offline"
    online = "online"
    disabled = "disabled"


@dataclass
class TaskConfig:
    """An offline task: a dataset and how its policies are evaluated.

    ``goal_region`` and ``action_mode`` must match the dataset's metadata; evaluation goals
    come from ``eval_goal_region`` (the full annulus for both tasks) and, with ``per_half``,
    are also scored per half (left = seen in an ``ood`` dataset, right = unseen).
    """

    name: str = MISSING
    dataset: str = MISSING  # dataset directory, relative to the launch directory
    goal_region: str = "full"
    action_mode: str = "paper"
    eval_goal_region: str = "full"
    per_half: bool = False


@dataclass
class LoggerConfig:
    """TorchRL loggers: wandb (``offline`` needs no account or network) and CSV (always)."""

    wandb: WandbMode = WandbMode.offline
    project: str = "disa-iql"


@dataclass
class ExperimentConfig:
    """Schedule of a run; intervals are in gradient steps, goal counts in episodes."""

    name: str = "default"
    steps: int = 60_000
    batch_size: int = 256
    log_interval: int = 100
    eval_interval: int = 5_000
    eval_goals: int = 100  # periodic evaluations (the first goals of the fixed set)
    final_eval_goals: int = 500
    eval_max_steps: int = 150
    checkpoint_interval: int = 1_000
    progress: bool = True
    # when set, every Adam learning rate of the algorithm (its ``lr_*`` keys), e.g. a shorter
    # schedule with a larger step size; ``None`` keeps the algo config's own rates
    learning_rate: float | None = None
    fail_at_step: int | None = None  # debug: raise SimulatedFailure right after this step


class ObservationMode(Enum):
    standardize = "standardize"
    raw = "raw"


class RewardMode(Enum):
    scale = "scale"
    minmax = "minmax"
    authors = "authors"
    raw = "raw"


class TimeLimitMode(Enum):
    truncation = "truncation"
    terminal = "terminal"


@dataclass
class PreprocessConfig:
    """What the learner sees of the dataset (:mod:`disa_iql.data.preprocess`); defaults chosen
    from the baseline ablation (``results/BASELINES.md``, ``docs/baselines.md``)."""

    observation: ObservationMode = ObservationMode.raw
    reward: RewardMode = RewardMode.scale
    time_limit: TimeLimitMode = TimeLimitMode.truncation


@dataclass
class CountsConfig:
    """Visitation counter of the count-based penalties (see :mod:`disa_iql.counts`)."""

    num_tables: int = 5
    target_median: float = 20.0
    seed: int = 0


@dataclass
class TrainConfig:
    task: TaskConfig = MISSING
    algo: Any = MISSING  # typed by the algo group's own schema
    penalty: Any = MISSING  # typed by the penalty group's own schema (used by disa_iql only)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    counts: CountsConfig = field(default_factory=CountsConfig)
    data_dir: str = "data"  # where the task datasets live (task.dataset: <data_dir>/<name>)
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda | cuda:<index>
    threads: int = 1  # torch intra-op threads (one per job in parallel multiruns)
    resume: bool = True  # continue from the run directory's latest checkpoint


#: keys that may change between a run and its resumption
RUNTIME_KEYS = ("logger", "device", "threads", "resume", "experiment.progress",
                "experiment.fail_at_step")  # fmt: skip


def run_name(algo: str, penalty: str) -> str:
    """Run directory name: the penalty is part of it for DiSA-IQL only."""
    return f"{algo}_{penalty}" if algo == "disa_iql" else algo


def apply_experiment_learning_rate(cfg: Any) -> None:
    """Set every ``algo.lr_*`` to ``experiment.learning_rate`` when that is given (in place)."""
    rate = cfg.experiment.learning_rate
    if rate is None:
        return
    if rate <= 0:
        raise ConfigError(f"experiment.learning_rate must be positive, got {rate}")
    for key in [k for k in cfg.algo if str(k).startswith("lr_")]:
        cfg.algo[key] = rate


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; ``cuda`` without a GPU is a ConfigError."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"device={name!r} is not a device; use auto, cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={name} but no CUDA GPU is available; use device=cpu or auto")
    return device


def validate(cfg: Any, dataset_root: Path) -> None:
    """Checks that need no data: positive schedule, known device, existing dataset."""
    exp = cfg.experiment
    for key in ("steps", "batch_size", "log_interval", "eval_interval", "eval_goals",
                "final_eval_goals", "eval_max_steps", "checkpoint_interval"):  # fmt: skip
        if exp[key] <= 0:
            raise ConfigError(f"experiment.{key} must be positive, got {exp[key]}")
    resolve_device(cfg.device)
    if cfg.threads <= 0:
        raise ConfigError(f"threads must be positive, got {cfg.threads}")
    if not (dataset_root / "metadata.json").exists():
        raise ConfigError(
            f"task.dataset={cfg.task.dataset!r}: no dataset at {dataset_root}; generate it with "
            "`make datasets` (or python -m disa_iql.data generate ...) or set task.dataset=<dir>"
        )


def check_dataset_matches(task: Any, metadata: dict) -> None:
    """The dataset's env settings must match the task's (``goal_region``, ``action_mode``)."""
    for key in ("goal_region", "action_mode"):
        if metadata["env"][key] != task[key]:
            raise ConfigError(
                f"task {task.name!r} expects {key}={task[key]!r} but dataset {task.dataset!r} "
                f"has {metadata['env'][key]!r}; set task.{key}={metadata['env'][key]} or "
                "pick the matching dataset"
            )


def register_train_configs() -> None:
    """Store the schemas (``train_schema``, ``<group>/<group>_schema``) in the ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="task", name="task_schema", node=TaskConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
    cs.store(group="experiment", name="experiment_schema", node=ExperimentConfig)
    if not OmegaConf.has_resolver("run_name"):
        OmegaConf.register_new_resolver("run_name", run_name)


register_train_configs()
