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
    run_dir/results.json                  final metrics, losses, timings
    run_dir/wandb/                        offline wandb run (unless logger.wandb=disabled)

``seeds=[0,1,2]`` trains those seeds in one job, stacked into one vmapped update
(:mod:`disa_iql.algorithms.stacked`), each writing the run directory above of its own
single-seed run (:func:`seed_run_dirs`); one seed's run is :mod:`disa_iql.train.seed_run`.
"""

from __future__ import annotations

import json
import time
from contextlib import ExitStack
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
from disa_iql.data.validate import read_metadata
from disa_iql.errors import reported_errors
from disa_iql.train.checkpoint import LATEST, checkpoints_in, load_resumable
from disa_iql.train.config import (
    RUNTIME_KEYS,
    ConfigError,
    apply_experiment_learning_rate,
    check_dataset_matches,
    resolve_device,
    seed_run_dirs,
    upgrade_config,
    validate,
)
from disa_iql.train.lock import RunLock
from disa_iql.train.loop import train_loop
from disa_iql.train.seed_run import SeedRun

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            flat |= _flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _identity(config: dict[str, Any]) -> dict[str, Any]:
    """The config keys that define a run (runtime keys such as ``device`` excluded), in
    today's layout (:func:`upgrade_config`: runs recorded before ``algo.penalty`` match)."""
    flat = _flatten(upgrade_config(config))
    return {k: v for k, v in flat.items() if not any(k.startswith(r) for r in RUNTIME_KEYS)}


#: the config keys whose values become directories of the run and sweep paths (train.yaml)
def _changes(saved: dict[str, Any], now: dict[str, Any]) -> str:
    """``key: saved -> now`` for every identity key that differs (``""``: the same run)."""
    a, b = _identity(saved), _identity(now)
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


def check_same_run(run_dir: Path, config: dict[str, Any]) -> None:
    """Refuse ``run_dir`` when its ``config.json`` is of another config (before anything is
    written there): the message lists the changed keys."""
    config_file = run_dir / "config.json"
    if config_file.exists() and (diff := _changes(_read_record(config_file), config)):
        raise ConfigError(
            f"{run_dir} holds a run of a different config ({config_file.name}: {diff}); choose "
            "another hydra.run.dir for the new config or delete the old run directory"
        )


def finished_results(run_dir: Path, config: dict[str, Any]) -> dict[str, Any] | None:
    """The results of a finished run of ``config`` in ``run_dir`` read from its records alone
    (``results.json`` at the full step count and ``config.json`` of the same identity), e.g.
    runs restored from ``results/runs/`` without their checkpoints; ``None`` otherwise."""
    results_file, config_file = run_dir / "results.json", run_dir / "config.json"
    if not (results_file.exists() and config_file.exists()):
        return None
    results = _read_record(results_file)
    same = not _changes(_read_record(config_file), config)
    return results if same and results.get("steps") == config["experiment"]["steps"] else None


def resume_state(path: Path, cfg: DictConfig, config: dict[str, Any]) -> dict[str, Any] | None:
    """The checkpoint to continue from: ``path`` (``latest.pt``), else ``previous.pt`` beside
    it when ``path`` is damaged (:func:`load_resumable`); ``None`` for a fresh run. Refuses a
    checkpoint of another config."""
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
    return state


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
    check_dataset_matches(cfg, read_metadata(dataset_root))
    seeds = list(cfg.seeds)
    runs = []
    for seed, seed_dir in zip(seeds or [cfg.seed], seed_run_dirs(run_dir, cfg.seed, seeds),
                              strict=True):  # fmt: skip
        seed_cfg = cfg.copy()
        seed_cfg.seed, seed_cfg.seeds = seed, []
        runs.append((seed_cfg, seed_dir))
    with ExitStack() as locks:
        for _, seed_dir in runs:
            locks.enter_context(RunLock(seed_dir))  # one writer per run directory
        results = _train(runs, dataset_root, device)
    return results[seeds.index(cfg.seed) if seeds else 0]


def _finished_or_state(
    cfg: DictConfig, run_dir: Path, config: dict[str, Any]
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """``(results, None)`` for a finished run, else ``(None, checkpoint state or None)``."""
    check_same_run(run_dir, config)
    ckpt_path = run_dir / "checkpoints" / LATEST
    no_checkpoint = not checkpoints_in(ckpt_path.parent)
    if cfg.resume and no_checkpoint and (found := finished_results(run_dir, config)):
        print(f"{run_dir} is complete (results.json of the same config); kept")
        return found, None
    state = resume_state(ckpt_path, cfg, config)
    done = state is not None and state["step"] >= cfg.experiment.steps
    if done and (run_dir / "results.json").exists():
        print(f"{run_dir} is complete (step {state['step']}); results.json kept")
        return json.loads((run_dir / "results.json").read_text()), None
    return None, state


def _train(
    runs: list[tuple[DictConfig, Path]], dataset_root: Path, device: torch.device
) -> list[dict[str, Any]]:
    """:func:`run` once the run directories are locked: each run resumed or started (or kept
    when finished), the unfinished ones trained (stacked when there are several) and
    evaluated; results in the order of ``runs``."""
    results: list[dict[str, Any] | None] = []
    todo: list[tuple[int, DictConfig, Path, dict[str, Any], dict[str, Any] | None]] = []
    for index, (cfg, run_dir) in enumerate(runs):
        config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        found, state = _finished_or_state(cfg, run_dir, config)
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
    ds = open_dataset(dataset_root)
    seed_runs = [SeedRun.build(cfg, run_dir, config, ds, device, state)
                 for _, cfg, run_dir, config, state in todo]  # fmt: skip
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
    if hydra_cfg.mode == RunMode.MULTIRUN:  # the launcher records a failed job; the summary
        return run(cfg, Path(hydra_cfg.runtime.output_dir))  # lists it with its message
    with reported_errors():
        return run(cfg, Path(hydra_cfg.runtime.output_dir))
