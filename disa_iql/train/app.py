"""Run setup and the Hydra entry point of offline training (config ``conf/train.yaml``).

``run(cfg, run_dir)`` validates the config, opens the dataset, builds the algorithm (or
restores it from ``run_dir/checkpoints/latest.pt``), trains, evaluates and writes::

    run_dir/config.yaml, config.json      resolved config
    run_dir/code_version.json
    run_dir/metrics.csv, metrics.json     one row per log / evaluation step (the plain copy)
    run_dir/checkpoints/latest.pt         weights-only, atomic, SHA-256 sidecar (checkpoint.py)
    run_dir/checkpoints/previous.pt       the checkpoint before, for a damaged latest.pt
    run_dir/.lock                         while a run writes the directory (lock.py)
    run_dir/eval/                         final evaluation: metrics.json, trajectories.npz/.png
    run_dir/curves.png                    periodic evaluations against steps
                                          (the PNGs unless experiment.figures=false)
    run_dir/results.json                  final metrics, losses, timings
    run_dir/wandb/                        offline wandb run (unless logger.wandb=disabled)

``seeds=[0,1,2]`` trains those seeds in one job, stacked into one vmapped update
(:mod:`disa_iql.algorithms.stacked`), each writing the run directory above of its own
single-seed run (:func:`seed_run_dirs`); one seed's run is :mod:`disa_iql.train.seed_run`.

A run knows its data: ``config.json``, the checkpoints and ``results.json`` record the
dataset's identity (size and content checksum, :func:`~disa_iql.train.config.dataset_identity`),
and resuming or keeping a run of other data is refused (``retrain=true`` trains it again from
step 0). Records from before identities were recorded are accepted, with a note. A run
directory inside a dataset, or holding a symbolic link where the app writes, is refused; a
full disk or a read-only run directory is one line (:func:`reported_disk_errors`).
"""

from __future__ import annotations

import errno
import json
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDictBase

from disa_iql.algorithms.stacked import StackedAlgorithm
from disa_iql.data import open_dataset
from disa_iql.data.layout import FORMAT, METADATA_FILE
from disa_iql.data.validate import read_metadata
from disa_iql.errors import UserError, reported_errors
from disa_iql.train.checkpoint import (
    CHECKSUM_SUFFIX,
    LATEST,
    PREVIOUS,
    checkpoints_in,
    load_resumable,
)
from disa_iql.train.config import (
    ConfigError,
    apply_experiment_learning_rate,
    check_dataset_matches,
    dataset_identity,
    describe_identity,
    resolve_device,
    seed_run_dirs,
    validate,
)
from disa_iql.train.lock import LOCK_FILE, RunLock
from disa_iql.train.loop import train_loop
from disa_iql.train.runkey import DATASET_KEY, identity
from disa_iql.train.seed_run import SeedRun

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")
#: the files the app writes in a run directory (atomically: temporaries of these names)
RUN_FILES = (
    "config.yaml",
    "config.json",
    "code_version.json",
    "metrics.csv",
    "metrics.json",
    "results.json",
    "curves.png",
)
#: the files of ``checkpoints/``
CHECKPOINT_FILES = tuple(n + s for n in (LATEST, PREVIOUS) for s in ("", CHECKSUM_SUFFIX))
#: the directories the app writes into (what is inside them is checked for links too)
RUN_SUBDIRS = ("checkpoints", "eval")
#: the files written atomically (through temporaries) in the run directory and its subdirs
ATOMIC_FILES = {".": RUN_FILES, "checkpoints": CHECKPOINT_FILES, "eval": ("metrics.json",)}
#: the error numbers of a file system that cannot take a write, and of a forbidden file
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})
PERMISSION_ERRNOS = frozenset({errno.EACCES, errno.EPERM})


def _changes(saved: dict[str, Any], now: dict[str, Any]) -> str:
    """``key: saved -> now`` for every identity key that differs (``""``: the same run)."""
    a, b = identity(saved), identity(now)
    changed = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    return ", ".join(f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in changed)


def _read_record(path: Path) -> Any:
    """A run record (JSON) of the run directory; a ConfigError naming it when unreadable."""
    try:
        return json.loads(path.read_text())
    except ValueError as error:
        raise ConfigError(
            f"{path} is not valid JSON ({error}); delete the run directory {path.parent} or "
            "choose another hydra.run.dir"
        ) from None


#: a dataset's path and identity (:func:`~disa_iql.train.config.dataset_identity`)
Data = tuple[Path, dict[str, Any]]


def check_same_data(record: Path, recorded: dict[str, Any] | None, data: Data) -> None:
    """Refuse a run ``record`` (``config.json``, a checkpoint, ``results.json``) of other data
    than ``data`` (path, identity); ``recorded`` ``None``: written before runs recorded their
    data, accepted."""
    dataset, identity = data
    if recorded is None or recorded == identity:
        return
    raise ConfigError(
        f"{record} is of a run trained on other data than {dataset} holds now (trained on "
        f"{describe_identity(recorded)}; now {describe_identity(identity)}): the dataset was "
        "regenerated or replaced. Train in a new run directory (hydra.run.dir=...), or rerun "
        "with retrain=true to train this run again from step 0 on the new data"
    )


def check_same_run(run_dir: Path, config: dict[str, Any], data: Data | None) -> None:
    """Refuse ``run_dir`` when its ``config.json`` is of another config (before anything is
    written there): the message lists the changed keys; with ``data``, also one of other data
    (:func:`check_same_data`)."""
    config_file = run_dir / "config.json"
    if not config_file.exists():
        return
    saved = _read_record(config_file)
    if diff := _changes(saved, config):
        raise ConfigError(
            f"{run_dir} holds a run of a different config ({config_file.name}: {diff}); choose "
            "another hydra.run.dir for the new config or delete the old run directory"
        )
    if data is None:
        return
    if DATASET_KEY not in saved:
        print(
            f"note: {config_file} records no dataset identity (a run from before runs recorded "
            f"it): taken to be of {data[0]}"
        )
    check_same_data(config_file, saved.get(DATASET_KEY), data)


def finished_results(run_dir: Path, config: dict[str, Any], data: Data) -> dict[str, Any] | None:
    """The results of a finished run of ``config`` in ``run_dir`` read from its records alone
    (``results.json`` at the full step count and ``config.json`` of the same identity), e.g.
    runs restored from ``results/runs/`` without their checkpoints; ``None`` otherwise. Refuses
    results of other ``data``."""
    results_file, config_file = run_dir / "results.json", run_dir / "config.json"
    if not (results_file.exists() and config_file.exists()):
        return None
    results = _read_record(results_file)
    same = not _changes(_read_record(config_file), config)
    if not (same and results.get("steps") == config["experiment"]["steps"]):
        return None
    check_same_data(results_file, results.get(DATASET_KEY), data)
    return results


def resume_state(
    path: Path, cfg: DictConfig, config: dict[str, Any], data: Data
) -> dict[str, Any] | None:
    """The checkpoint to continue from: ``path`` (``latest.pt``), else ``previous.pt`` beside
    it when ``path`` is damaged (:func:`load_resumable`), with its ``path`` added; ``None`` for
    a fresh run. Refuses a checkpoint of another config or of other ``data``."""
    found = load_resumable(path.parent)
    if found is None:
        return None
    state, path = found
    if not cfg.resume:
        raise ConfigError(
            f"{path} holds a checkpoint at step {state['step']} and resume=false; rerun with "
            "resume=true to continue it, delete it, or choose another hydra.run.dir"
        )
    if diff := _changes(state["meta"]["config"], config):
        raise ConfigError(
            f"{path} was written by a different config ({diff}); choose another "
            "hydra.run.dir for the new config or delete the old run directory"
        )
    check_same_data(path, state["meta"].get("dataset"), data)
    return {**state, "path": str(path)}


def _holds_dataset(path: Path) -> bool:
    """Whether ``path`` is a dataset directory (a ``metadata.json`` of the dataset format)."""
    try:
        meta = json.loads((path / METADATA_FILE).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT


def dataset_around(run_dir: Path) -> Path | None:
    """The dataset directory that is ``run_dir`` or holds it, if any."""
    run_dir = run_dir.absolute()
    return next((p for p in (run_dir, *run_dir.parents) if _holds_dataset(p)), None)


def check_run_dir(run_dir: Path) -> None:
    """Refuse a run directory inside a dataset, or one where a file or directory the app
    writes (:data:`RUN_FILES`, :data:`RUN_SUBDIRS` and what is in them, the lock) is a
    symbolic link: the app never writes through a link planted in a run directory."""
    if (dataset := dataset_around(run_dir)) is not None:
        raise ConfigError(
            f"hydra.run.dir={run_dir} is inside the dataset {dataset}: the run's files would "
            "be written into the dataset; choose a run directory outside it (the default is "
            "runs/train/<task>/<algo>_seed<seed>)"
        )
    entries = [run_dir / name for name in (*RUN_FILES, *RUN_SUBDIRS, LOCK_FILE, "wandb")]
    for sub in RUN_SUBDIRS:
        if (run_dir / sub).is_dir() and not (run_dir / sub).is_symlink():
            entries += sorted((run_dir / sub).iterdir())
    if links := [str(p) for p in entries if p.is_symlink()]:
        raise ConfigError(
            f"symbolic link in the run directory: {', '.join(links)}; the app writes its own "
            "files there and never through a link: remove it or choose another hydra.run.dir"
        )


@contextmanager
def reported_disk_errors(run_dirs: list[Path]) -> Iterator[None]:
    """Turn a full disk, a quota or a read-only file system (an ``OSError`` of
    :data:`DISK_ERRNOS`), or a forbidden file in a run directory, into a UserError naming the
    run directories; checkpoints are written beside their previous ones and renamed, so
    latest.pt / previous.pt stay intact."""
    try:
        yield
    except OSError as error:
        file = Path(error.filename).absolute() if isinstance(error.filename, str) else None
        ours = file is not None and any(file.is_relative_to(d.absolute()) for d in run_dirs)
        if not (error.errno in DISK_ERRNOS or (error.errno in PERMISSION_ERRNOS and ours)):
            raise
        where = f" ({error.filename})" if error.filename else ""
        dirs = ", ".join(str(d) for d in run_dirs)
        raise UserError(
            f"cannot write the run directory {dirs}: {error.strerror}{where}; free space or "
            "fix its permissions (or choose another hydra.run.dir), then rerun the same "
            "command: it resumes from the last checkpoint, which this failure left intact"
        ) from None


def remove_stale_temporaries(lock: RunLock, run_dir: Path) -> None:
    """Remove the temporaries that killed writers left in ``run_dir`` (``lock``: its lock,
    held), with a note of how many."""
    removed = [
        path
        for sub, names in ATOMIC_FILES.items()
        for path in lock.remove_stale_temporaries(run_dir / sub, names)
    ]
    if removed:
        print(f"removed {len(removed)} temporary file(s) of killed runs in {run_dir}")


def clear_run(run_dir: Path) -> None:
    """Remove a run's checkpoints and ``results.json`` (``retrain=true``), with a note."""
    paths = [run_dir / "checkpoints" / n for n in CHECKPOINT_FILES] + [run_dir / "results.json"]
    if gone := [p for p in paths if p.exists()]:
        for path in gone:
            path.unlink()
        print(
            f"retrain=true: training {run_dir} again from step 0 (removed "
            f"{', '.join(p.name for p in gone)})"
        )


def run(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Train (or resume) the run of ``cfg`` in ``run_dir`` and evaluate it; returns results.

    With ``cfg.seeds`` (e.g. ``[0, 1, 2]``) the job trains every listed seed, stacked into one
    vmapped update (:mod:`disa_iql.algorithms.stacked`), each in its own run directory
    (:func:`seed_run_dirs`), and returns the results of ``cfg.seed``'s."""
    dataset_root = Path(to_absolute_path(cfg.task.dataset))
    validate(cfg, dataset_root)
    apply_experiment_learning_rate(cfg)
    device = resolve_device(cfg.device)
    torch.set_num_threads(cfg.threads)
    metadata = read_metadata(dataset_root)
    check_dataset_matches(cfg, metadata)
    seeds = list(cfg.seeds)
    runs = []
    for seed, seed_dir in zip(
        seeds or [cfg.seed], seed_run_dirs(run_dir, cfg.seed, seeds), strict=True
    ):
        check_run_dir(seed_dir)
        seed_cfg = cfg.copy()
        seed_cfg.seed, seed_cfg.seeds = seed, []
        runs.append((seed_cfg, seed_dir))
    data = (dataset_root, dataset_identity(metadata))
    with reported_disk_errors([d for _, d in runs]), ExitStack() as locks:
        for _, seed_dir in runs:
            lock = locks.enter_context(RunLock(seed_dir))  # one writer per run directory
            remove_stale_temporaries(lock, seed_dir)
        results = _train(runs, data, device)
    return results[seeds.index(cfg.seed) if seeds else 0]


def _finished_or_state(
    cfg: DictConfig, run_dir: Path, config: dict[str, Any], data: Data
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """``(results, None)`` for a finished run, else ``(None, checkpoint state or None)``;
    with ``retrain=true`` a run of other data starts again from step 0."""
    check_same_run(run_dir, config, None if cfg.retrain else data)
    if cfg.retrain:
        clear_run(run_dir)
    ckpt_path = run_dir / "checkpoints" / LATEST
    no_checkpoint = not checkpoints_in(ckpt_path.parent)
    if cfg.resume and no_checkpoint and (found := finished_results(run_dir, config, data)):
        print(f"{run_dir} is complete (results.json of the same config); kept")
        return found, None
    state = resume_state(ckpt_path, cfg, config, data)
    done = state is not None and state["step"] >= cfg.experiment.steps
    if done and (run_dir / "results.json").exists():
        results = _read_record(run_dir / "results.json")
        check_same_data(run_dir / "results.json", results.get(DATASET_KEY), data)
        print(f"{run_dir} is complete (step {state['step']}); results.json kept")
        return results, None
    return None, state


def _train(
    runs: list[tuple[DictConfig, Path]], data: Data, device: torch.device
) -> list[dict[str, Any]]:
    """:func:`run` once the run directories are locked: each run resumed or started (or kept
    when finished), the unfinished ones trained (stacked when there are several) and
    evaluated; results in the order of ``runs``."""
    results: list[dict[str, Any] | None] = []
    todo: list[tuple[int, DictConfig, Path, dict[str, Any], dict[str, Any] | None]] = []
    for index, (cfg, run_dir) in enumerate(runs):
        config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        found, state = _finished_or_state(cfg, run_dir, config, data)
        results.append(found)
        if found is None:
            todo.append((index, cfg, run_dir, config, state))
    if not todo:
        return results
    starts = {0 if state is None else int(state["step"]) for *_, state in todo}
    if len(starts) > 1:
        dirs = ", ".join(str(run_dir) for _, _, run_dir, _, _ in todo)
        raise ConfigError(
            f"stacked seeds must continue from the same step, but their checkpoints are at "
            f"steps {sorted(starts)} ({dirs}); resume them one per job (seed=<k>, no seeds=)"
        )
    ds = open_dataset(data[0])
    seed_runs = [
        SeedRun.build(cfg, run_dir, config, ds, device, state)
        for _, cfg, run_dir, config, state in todo
    ]
    algo, stacked = seed_runs[0].algo, [r.cfg.seed for r in seed_runs]
    if len(seed_runs) > 1:
        algo = StackedAlgorithm.of([r.algo for r in seed_runs])
        buffers = [r.buffer for r in seed_runs]

        def sample() -> TensorDictBase:
            return torch.stack([buffer.sample() for buffer in buffers])
    else:
        sample = seed_runs[0].buffer.sample
    for seed_run in seed_runs:
        seed_run.restore()
    exp = runs[0][0].experiment
    try:
        t0 = time.perf_counter()
        train_loop(algo, sample, exp, seed_runs[0].start, seed_runs)
        train_s = time.perf_counter() - t0
        finals = [seed_run.final_evaluation() for seed_run in seed_runs]
    finally:
        for seed_run in seed_runs:
            seed_run.close_loggers()
    for (index, *_), seed_run, (result, eval_s) in zip(todo, seed_runs, finals, strict=True):
        timing = {"train_s_this_launch": train_s, "final_eval_s": eval_s}
        results[index] = seed_run.write_results(
            result, timing, stacked if len(stacked) > 1 else None
        )
    return results


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg: DictConfig) -> dict[str, Any]:
    """``python -m disa_iql.train`` / ``disa-train``."""
    hydra_cfg = HydraConfig.get()
    run_dir = Path(hydra_cfg.runtime.output_dir)
    if dataset_around(run_dir) is not None:  # run() refuses it: undo what Hydra wrote there
        remove_hydra_records(run_dir, hydra_cfg)
    if hydra_cfg.mode == RunMode.MULTIRUN:  # the launcher records a failed job; the summary
        return run(cfg, run_dir)  # lists it with its message
    with reported_errors():
        return run(cfg, run_dir)


def remove_hydra_records(run_dir: Path, hydra_cfg: DictConfig) -> None:
    """Remove the records Hydra writes into a job's directory before the app runs (its
    ``output_subdir`` config files and an empty job log)."""
    if hydra_cfg.output_subdir is not None:
        records = run_dir / hydra_cfg.output_subdir
        for name in ("config.yaml", "hydra.yaml", "overrides.yaml"):
            (records / name).unlink(missing_ok=True)
        if records.is_dir() and not any(records.iterdir()):
            records.rmdir()
    log = run_dir / f"{hydra_cfg.job.name}.log"
    if log.is_file() and log.stat().st_size == 0:
        log.unlink()
