"""Structured (typed) configs of the training app and the checks run before any work.

``conf/train.yaml`` extends ``train_schema``; the groups ``task``, ``logger`` and
``experiment`` extend ``<group>_schema``; ``algo=<name>`` and ``penalty=<name>`` are the
config dataclasses registered by :mod:`disa_iql.algorithms` and :mod:`disa_iql.penalties`
(the penalty lands in ``algo.penalty``). A misspelt key or a wrong type therefore fails at
composition. Importing this module registers the schemas and the ``run_tag`` and
``dir_name`` resolvers.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, ClassVar

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from disa_iql.algorithms import algorithm_spec, run_tag
from disa_iql.errors import ConfigError, reported_errors
from disa_iql.penalties import PENALTY_REGISTRY, available_penalties
from disa_iql.plugins import load_plugins
from disa_iql.runinfo import check_name
from disa_iql.validation import AT_LEAST_ONE, POSITIVE, Bound, check_finite, check_node
from envs.goals import RADIUS_RANGE


class WandbMode(Enum):
    offline = "offline"
    online = "online"
    disabled = "disabled"


@dataclass
class TaskConfig:
    """An offline task: a dataset and how its policies are evaluated.

    ``goal_region``, ``radius_range`` and ``action_mode`` must match the dataset's metadata;
    evaluation goals come from ``eval_goal_region`` and ``eval_radius_range`` (the full
    annulus by default) and are also scored per 90 degree sector with ``per_sector``; the final
    evaluation scores the goals inside the dataset's region (``seen_``) and outside it
    (``unseen_``).
    """

    name: str = MISSING
    dataset: str = MISSING  # dataset directory, relative to the launch directory
    goal_region: str = "full"
    radius_range: list[float] = field(default_factory=lambda: list(RADIUS_RANGE))  # m
    action_mode: str = "paper"
    eval_goal_region: str = "full"
    eval_radius_range: list[float] = field(default_factory=lambda: list(RADIUS_RANGE))  # m
    per_sector: bool = False


#: the task keys of earlier runs that no longer exist: ``per_half`` scored the left / right
#: halves, now the dataset region's ``seen_`` / ``unseen_`` goals of every run
TASK_KEYS_REMOVED = ("per_half",)
#: the task keys added after runs were recorded, at their defaults (what those runs had)
TASK_DEFAULTS = {
    k: v
    for k, v in asdict(TaskConfig(name="", dataset="")).items()
    if k in ("radius_range", "eval_radius_range", "per_sector")
}


@dataclass
class LoggerConfig:
    """TorchRL's wandb logger (``offline`` needs no account or network); the plain
    ``metrics.csv`` / ``metrics.json`` copy is always written."""

    wandb: WandbMode = WandbMode.offline
    project: str = "disa-iql"


class Precision(Enum):
    """Dtype of the network matmuls in training (``bf16``: autocast, AMX tiles on CPUs that
    have them); parameters, gradients, optimiser state, targets and losses stay float32."""

    fp32 = "fp32"
    bf16 = "bf16"


MATMUL_DTYPES = {Precision.fp32: None, Precision.bf16: torch.bfloat16}


@dataclass
class ExperimentConfig:
    """Schedule of a run; intervals are in gradient steps, goal counts in episodes."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        key: AT_LEAST_ONE
        for key in (
            "steps",
            "batch_size",
            "log_interval",
            "eval_interval",
            "eval_goals",
            "final_eval_goals",
            "eval_max_steps",
            "checkpoint_interval",
        )
    } | {"learning_rate": POSITIVE, "max_loss": POSITIVE}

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
    # the run's PNGs (curves.png, eval/trajectories.png); false: its numbers and
    # eval/trajectories.npz only (sweeps whose reports draw their own figures, tests)
    figures: bool = True
    # when set, every Adam learning rate of the algorithm (its ``lr_*`` keys), e.g. a shorter
    # schedule with a larger step size; ``None`` keeps the algo config's own rates
    learning_rate: float | None = None
    precision: Precision = Precision.fp32  # of the network matmuls in training (Precision)
    fail_at_step: int | None = None  # debug: raise SimulatedFailure right after this step
    # a logged loss beyond this magnitude stops the run as diverged (non-finite ones always
    # do): above the recorded runs' largest, 2.6e15 (penalty_scale wasserstein-3, collapsed)
    max_loss: float = 1e16


class ObservationMode(Enum):
    standardize = "standardize"
    raw = "raw"


class RewardMode(Enum):
    scale = "scale"
    minmax = "minmax"
    authors = "authors"
    authors_cql = "authors_cql"
    return_range = "return_range"  # IQL's D4RL normalisation: episode returns span 1000
    raw = "raw"


class TimeLimitMode(Enum):
    truncation = "truncation"
    terminal = "terminal"


@dataclass
class PreprocessConfig:
    """What the learner sees of the dataset (:mod:`disa_iql.data.preprocess`); defaults chosen
    from the baseline ablation (``results/baselines/REPORT.md``, ``docs/baselines.md``)."""

    observation: ObservationMode = ObservationMode.raw
    reward: RewardMode = RewardMode.scale
    time_limit: TimeLimitMode = TimeLimitMode.truncation


@dataclass
class CountsConfig:
    """Visitation counter of the count-based penalties (see :mod:`disa_iql.counts`)."""

    BOUNDS: ClassVar[dict[str, Bound]] = {"num_tables": AT_LEAST_ONE, "target_median": POSITIVE}

    num_tables: int = 5
    target_median: float = 20.0
    seed: int = 0


@dataclass
class TrainConfig:
    task: TaskConfig = MISSING
    algo: Any = MISSING  # typed by the algorithm's config dataclass (penalty included)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    counts: CountsConfig = field(default_factory=CountsConfig)
    data_dir: str = "data"  # where the task datasets live (task.dataset: <data_dir>/<name>)
    seed: int = 0
    #: e.g. [0, 1, 2]: train these seeds in one job, stacked (disa_iql.algorithms.stacked),
    #: each in its own run directory (the job's with the seed replaced); []: only ``seed``
    seeds: list[int] = field(default_factory=list)
    device: str = "auto"  # auto | cpu | cuda | cuda:<index>
    threads: int = 1  # torch intra-op threads (one per job in parallel multiruns)
    resume: bool = True  # continue from the run directory's latest checkpoint
    #: train from step 0 even where the run directory holds a run of this config trained on
    #: other data (its checkpoints and results are replaced)
    retrain: bool = False


#: keys that may change between a run and its resumption
RUNTIME_KEYS = (
    "logger",
    "device",
    "threads",
    "resume",
    "retrain",
    "seeds",
    "experiment.progress",
    "experiment.figures",
    "experiment.fail_at_step",
    "experiment.max_loss",
)


def seed_run_dirs(output_dir: Path, seed: int, seeds: list[int]) -> list[Path]:
    """The run directory of each of ``seeds``: the job's ``output_dir`` (``..._seed<seed>``)
    with its seed replaced; ``[output_dir]`` without ``seeds``."""
    if not seeds:
        return [output_dir]
    suffix = f"_seed{seed}"
    if seed not in seeds or not output_dir.name.endswith(suffix):
        raise ConfigError(
            f"seeds={list(seeds)} trains each seed in its own run directory, named like the "
            f"job's {output_dir.name!r} (which must end in _seed<seed>) with the seed replaced; "
            f"seed={seed} must be one of them: add seed={seeds[0]}"
        )
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds={list(seeds)} repeats a seed; list each seed once")
    stem = output_dir.name[: -len(suffix)]
    return [output_dir.with_name(f"{stem}_seed{k}") for k in seeds]


def run_tag_of(algo: Any) -> str:
    """Resolver ``${run_tag:${algo}}``: :func:`~disa_iql.algorithms.run_tag` of an ``algo``
    node, each name checked as a directory name."""
    name = check_name("algo.name", algo.name)
    if "penalty" not in algo:
        return run_tag(name)
    if OmegaConf.is_missing(algo, "penalty"):
        raise ConfigError(
            f"algo={name} holds a penalty but none is selected; add penalty=<name> "
            f"(registered: {', '.join(available_penalties())})"
        )
    return run_tag(name, check_name("algo.penalty.name", algo.penalty.name))


#: algorithm and penalty keys added after runs were recorded (their defaults are what those
#: runs had)
ALGO_KEYS_ADDED = (
    "q_estimate",
    "qvalue_fit",
    "update_order",
    "alpha_horizon",
    "max_q_backup",
    "with_lagrange",
    "lagrange_threshold",
    "lr_alpha_prime",
)
PENALTY_KEYS_ADDED = ("kl_form", "unit_counts")


def _defaults(config: type, keys: tuple[str, ...]) -> dict[str, Any]:
    node = OmegaConf.to_container(OmegaConf.structured(config), enum_to_str=True)
    return {k: node[k] for k in keys if k in node}


def upgrade_algo(algo: dict[str, Any]) -> dict[str, Any]:
    """An ``algo`` node with the keys added since it was recorded, at their defaults."""
    algo = {**_defaults(algorithm_spec(algo["name"]).config, ALGO_KEYS_ADDED), **algo}
    penalty = algo.get("penalty")
    if isinstance(penalty, dict) and penalty.get("name") in PENALTY_REGISTRY:
        config = PENALTY_REGISTRY[penalty["name"]].Config
        algo["penalty"] = {**_defaults(config, PENALTY_KEYS_ADDED), **penalty}
    return algo


def upgrade_config(config: dict[str, Any]) -> dict[str, Any]:
    """A resolved train config of an earlier layout in today's (a copy; today's unchanged):
    the top-level ``penalty`` moves into ``algo`` for a penalised algorithm and is dropped
    for the others (it was recorded but unused), the unused ``algo.batch_size`` goes, and
    runs from before ``experiment.precision`` were float32 and those from before the task's
    radius and sector keys had their defaults (the full annulus, no sectors; the removed
    ``per_half`` goes), as those from
    before the keys of :data:`ALGO_KEYS_ADDED` and :data:`PENALTY_KEYS_ADDED` had theirs."""
    config = dict(config)
    penalty = config.pop("penalty", None)
    if "algo" in config:
        algo = {k: v for k, v in config["algo"].items() if k != "batch_size"}
        if penalty is not None and algorithm_spec(algo["name"]).penalised:
            algo.setdefault("penalty", penalty)
        config["algo"] = upgrade_algo(algo)
    if "experiment" in config:
        config["experiment"] = {"precision": Precision.fp32.value, **config["experiment"]}
    if "task" in config:
        task = {k: v for k, v in config["task"].items() if k not in TASK_KEYS_REMOVED}
        config["task"] = {**TASK_DEFAULTS, **task}
    return config


#: the longest directory name most file systems allow (bytes)
NAME_MAX = 255


def check_dir_name(key: str, value: object) -> str:
    """``value`` as one directory of a run or sweep path: a valid name
    (:func:`~disa_iql.runinfo.check_name`), not ``.`` (the parent's directory itself) and
    no longer than a file name may be; else a ConfigError."""
    name = check_name(key, value)
    if not name.strip("."):
        raise ConfigError(
            f"{key}={name!r} is not a valid name: it names the directory above it, so its "
            f"runs would mix with others'; e.g. {key}=my_{key.rsplit('.', 1)[-1]}"
        )
    if len(name.encode()) > NAME_MAX:
        raise ConfigError(
            f"{key} is {len(name.encode())} bytes long ({name[:20]}...); a directory name may "
            f"have at most {NAME_MAX}: choose a shorter {key}"
        )
    return name


def dir_name(key: str, value: str) -> str:
    """Resolver ``${dir_name:task.name,${task.name}}`` of the run and sweep paths: ``value``
    if it is a valid directory name (:func:`check_dir_name`), so Hydra never creates a
    directory outside ``runs/`` or ``multirun/``. Hydra resolves it before the app runs, so
    a bad name is reported here, in one line (:func:`~disa_iql.errors.reported_errors`)."""
    with reported_errors():
        return check_dir_name(key, value)


def apply_experiment_learning_rate(cfg: Any) -> None:
    """Set every ``algo.lr_*`` to ``experiment.learning_rate`` when that is given (in place)."""
    rate = cfg.experiment.learning_rate
    if rate is None:
        return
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
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(
            f"device={name!r} is not supported (training runs on cpu or cuda); "
            "use auto, cpu or cuda"
        )
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={name} but no CUDA GPU is available; use device=cpu or auto")
    if device.type == "cuda" and (device.index or 0) >= (count := torch.cuda.device_count()):
        raise ConfigError(
            f"device={name} but this machine has {count} CUDA GPU(s); use "
            f"device=cuda:0 .. cuda:{count - 1} or auto"
        )
    return device


#: the config nodes whose schemas declare value ranges (``BOUNDS``)
CHECKED_NODES = ("experiment", "algo", "counts")
#: names that become directories of run and sweep paths
NAME_KEYS = ("task.name", "experiment.name", "algo.name", "algo.penalty.name")


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_seed(key: str, seed: int) -> None:
    """A seed torch's generators accept (a 64-bit integer); else a ConfigError."""
    try:
        torch.Generator().manual_seed(seed)
    except (RuntimeError, ValueError):
        raise ConfigError(f"{key}={seed} is not a 64-bit seed; use e.g. {key}=0") from None


def check_machine(cfg: Any) -> None:
    """The settings whose meaning depends on this machine or on each other: the device, the
    threads against the usable cores, the seeds, the periodic evaluation's goals within the
    final evaluation's."""
    resolve_device(cfg.device)
    cores = usable_cores()
    if not 1 <= cfg.threads <= cores:
        raise ConfigError(
            f"threads={cfg.threads} but this machine lets the run use {cores} CPU core(s); "
            f"set threads=1..{cores}"
        )
    for key, seed in [
        ("seed", cfg.seed),
        ("counts.seed", cfg.counts.seed),
        *((f"seeds[{i}]", s) for i, s in enumerate(cfg.seeds)),
    ]:
        check_seed(key, seed)
    exp = cfg.experiment
    if exp.eval_goals > exp.final_eval_goals:
        raise ConfigError(
            f"experiment.eval_goals={exp.eval_goals} > experiment.final_eval_goals="
            f"{exp.final_eval_goals}: periodic evaluations use the first goals of the final "
            "evaluation's set; lower eval_goals or raise final_eval_goals"
        )


def validate(cfg: Any, dataset_root: Path) -> None:
    """Checks that need no data, before any work: every number finite, every value in its
    schema's range and meaningful on this machine (:func:`check_machine`), every name a
    directory name, existing dataset."""
    if algorithm_spec(cfg.algo.name).penalised and OmegaConf.is_missing(cfg.algo, "penalty"):
        # the penalty group is optional: an unknown penalty=<name> composes, leaving it unset
        raise ConfigError(
            f"algo.penalty is not set: the penalty=<name> override names no penalty config; "
            f"valid penalties: {', '.join(available_penalties())} (conf/penalty/ or a plugin's)"
        )
    check_finite(OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
    for key in NAME_KEYS:
        if (value := OmegaConf.select(cfg, key)) is not None:
            check_dir_name(key, value)
    for key in CHECKED_NODES:
        check_node(key, cfg[key])
    check_machine(cfg)
    if not (dataset_root / "metadata.json").exists():
        raise ConfigError(
            f"task.dataset={cfg.task.dataset!r}: no dataset at {dataset_root}; generate it with "
            "`make datasets` (or python -m disa_iql.data generate ...) or set task.dataset=<dir>"
        )


def check_dataset_matches(cfg: Any, metadata: dict) -> None:
    """The dataset must fit the run: the task's env settings (``goal_region``,
    ``action_mode``) equal the dataset's, and a batch is no larger than the dataset."""
    task = cfg.task
    for key in ("goal_region", "action_mode", "radius_range"):
        expected = list(task[key]) if key == "radius_range" else task[key]
        if metadata["env"].get(key, TASK_DEFAULTS.get(key)) != expected:
            raise ConfigError(
                f"task {task.name!r} expects {key}={expected!r} but dataset {task.dataset!r} "
                f"has {metadata['env'].get(key)!r}; set task.{key}={metadata['env'].get(key)} "
                "or pick the matching dataset"
            )
    size, batch = int(metadata["n_transitions"]), cfg.experiment.batch_size
    if batch > size:
        raise ConfigError(
            f"experiment.batch_size={batch} is larger than dataset {task.dataset!r} "
            f"({size} transitions); set experiment.batch_size<={size} or use a bigger dataset"
        )


def dataset_identity(metadata: dict) -> dict[str, Any]:
    """What identifies a dataset's contents: its size and one SHA-256 over the checksums of
    its arrays (``metadata.json``), whatever its path."""
    arrays = metadata["arrays"]
    listing = "".join(f"{key} {arrays[key]['sha256']}\n" for key in sorted(arrays))
    return {
        "n_transitions": int(metadata["n_transitions"]),
        "sha256": hashlib.sha256(listing.encode()).hexdigest(),
    }


def describe_identity(identity: dict[str, Any]) -> str:
    """``<n> transitions, sha256 <first 12 hex digits>``."""
    return f"{identity['n_transitions']} transitions, sha256 {identity['sha256'][:12]}"


def register_train_configs() -> None:
    """Store the schemas (``train_schema``, ``<group>/<group>_schema``) in the ConfigStore."""
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(group="task", name="task_schema", node=TaskConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)
    cs.store(group="experiment", name="experiment_schema", node=ExperimentConfig)
    for name, resolver in (("run_tag", run_tag_of), ("dir_name", dir_name)):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver)


load_plugins()  # user algorithms, penalties and tasks (DISA_IQL_PLUGINS), before composition
register_train_configs()
