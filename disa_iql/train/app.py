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
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from torchrl.data import ReplayBuffer
from torchrl.record.loggers import Logger
from torchrl.record.loggers.wandb import WandbLogger

from disa_iql.algorithms import Algorithm, run_tag
from disa_iql.counts import VisitationCounter
from disa_iql.data import OfflineDataset, Preprocess, open_dataset
from disa_iql.data.validate import read_metadata
from disa_iql.errors import reported_errors
from disa_iql.evaluate import evaluate_policy, save_evaluation
from disa_iql.runinfo import MetricsTable, code_version, native_cpu_bf16, write_json
from disa_iql.train.checkpoint import (
    LATEST,
    RunMeta,
    build_algorithm,
    checkpoints_in,
    env_policy,
    load_resumable,
    restore,
    save_checkpoint,
)
from disa_iql.train.config import (
    MATMUL_DTYPES,
    RUNTIME_KEYS,
    ConfigError,
    apply_experiment_learning_rate,
    check_dataset_matches,
    resolve_device,
    upgrade_config,
    validate,
)
from disa_iql.train.figures import plot_training_curves
from disa_iql.train.lock import RunLock
from disa_iql.train.loop import train_loop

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


def make_buffer(
    ds: OfflineDataset, algo: Algorithm, cfg: DictConfig, device: torch.device,
    sampler: torch.Generator,
) -> tuple[ReplayBuffer, dict[str, Any]]:  # fmt: skip
    """Replay buffer of preprocessed samples (``cfg.preprocess``) on ``device``, drawing
    indices from ``sampler``.

    Only the keys the loss and the preprocessing transforms read are kept (less to index per
    sample and to copy to a GPU).
    When the loss reads ``visit_count`` (a penalty that needs N(s, a)), the counts are
    computed once per transition (fitted on the dataset) and stored as a ``visit_count``
    [N, 1] column.
    """
    preprocess = Preprocess.from_config(cfg.preprocess)
    transform = ds.normalizer(preprocess)
    keys = [*algo.loss.in_keys, *(key for part in transform for key in part.in_keys)]
    data, info = ds.data.select(*keys, strict=False), {}
    if "visit_count" in algo.loss.in_keys:
        c = cfg.counts
        counter = VisitationCounter(c.num_tables, target_median=c.target_median, seed=c.seed)
        obs, act = data["observation"], data["action"]
        info = vars(counter.fit(obs, act))
        data.set("visit_count", counter.counts(obs, act).unsqueeze(-1))
    on_device = OfflineDataset(ds.path, ds.metadata, data.to(device))
    buffer = on_device.replay_buffer(
        cfg.experiment.batch_size, generator=sampler, preprocess=preprocess
    )
    return buffer, info


def warn_emulated_bf16(algo: Algorithm, device: torch.device) -> None:
    """Print a warning when a run asks for bf16 matmuls on a CPU that emulates them."""
    asked = [key for key, on in (
        ("experiment.precision", algo.matmul_dtype == torch.bfloat16),
        ("algo.precision", getattr(algo.loss, "precision", None) == "bf16"),
    ) if on]  # fmt: skip
    if device.type == "cpu" and asked and not native_cpu_bf16():
        print(f"warning: {' and '.join(asked)} = bf16 on a CPU without bf16 instructions (no "
              "AMX or AVX512-BF16): its bf16 matmuls are emulated, about 14x slower than fp32 "
              f"(BENCHMARKS.md); set {'=fp32 '.join(asked)}=fp32 to run in fp32 (a different "
              "run config)")  # fmt: skip


def make_loggers(cfg: DictConfig, run_dir: Path, name: str, config: dict) -> list[Logger]:
    """The TorchRL loggers beside the plain ``metrics.csv``/``metrics.json`` copy: wandb
    unless ``logger.wandb=disabled``."""
    loggers: list[Logger] = []
    mode = config["logger"]["wandb"]
    if mode != "disabled":
        loggers.append(
            WandbLogger(
                exp_name=name,
                offline=mode == "offline",
                save_dir=str(run_dir),
                project=cfg.logger.project,
                config=config,
                group=name,
            )
        )
    return loggers


def run(cfg: DictConfig, run_dir: Path) -> dict[str, Any]:
    """Train (or resume) the run of ``cfg`` in ``run_dir`` and evaluate it; returns results."""
    dataset_root = Path(to_absolute_path(cfg.task.dataset))
    validate(cfg, dataset_root)
    apply_experiment_learning_rate(cfg)
    device = resolve_device(cfg.device)
    torch.set_num_threads(cfg.threads)
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    check_dataset_matches(cfg, read_metadata(dataset_root))
    with RunLock(run_dir):  # one writer per run directory
        return _train(cfg, run_dir, config, dataset_root, device)


def _train(
    cfg: DictConfig, run_dir: Path, config: dict[str, Any], dataset_root: Path,
    device: torch.device,
) -> dict[str, Any]:  # fmt: skip
    """:func:`run` once the run directory is locked: resume or start, train, evaluate."""
    check_same_run(run_dir, config)
    ckpt_path = run_dir / "checkpoints" / LATEST
    no_checkpoint = not checkpoints_in(ckpt_path.parent)
    if cfg.resume and no_checkpoint and (found := finished_results(run_dir, config)):
        print(f"{run_dir} is complete (results.json of the same config); kept")
        return found
    state = resume_state(ckpt_path, cfg, config)
    done = state is not None and state["step"] >= cfg.experiment.steps
    if done and (run_dir / "results.json").exists():
        print(f"{run_dir} is complete (step {state['step']}); results.json kept")
        return json.loads((run_dir / "results.json").read_text())
    ds = open_dataset(dataset_root)
    run_dir.mkdir(parents=True, exist_ok=True)
    OmegaConf.save(config, run_dir / "config.yaml")
    write_json(run_dir / "config.json", config)
    write_json(run_dir / "code_version.json", {"code_version": code_version()})

    torch.manual_seed(cfg.seed)
    meta = RunMeta.from_dataset(config, ds)
    algo = build_algorithm(meta, device)
    algo.matmul_dtype = MATMUL_DTYPES[cfg.experiment.precision]
    warn_emulated_bf16(algo, device)
    sampler = torch.Generator(device=device).manual_seed(cfg.seed)
    buffer, count_stats = make_buffer(ds, algo, cfg, device, sampler)
    table = MetricsTable(run_dir / "metrics.csv")
    start = 0
    if state is not None:
        restore(algo, state, sampler)
        start, table.rows = int(state["step"]), list(state["metrics"])
        print(f"resuming {run_dir} from step {start}")

    penalty = config["algo"].get("penalty", {}).get("name")
    name = f"{cfg.task.name}_{run_tag(cfg.algo.name, penalty)}_seed{cfg.seed}"
    loggers = make_loggers(cfg, run_dir, name, config)
    policy = env_policy(algo, meta, device)
    task, exp = cfg.task, cfg.experiment

    def evaluate(n_goals: int, seen: tuple | None = None):
        return evaluate_policy(
            policy, task.action_mode, n_goals, max_steps=exp.eval_max_steps,
            per_half=task.per_half, device=device, goal_region=task.eval_goal_region,
            radius_range=tuple(task.eval_radius_range), per_sector=task.per_sector, seen=seen,
        )  # fmt: skip

    def log(row: dict[str, Any]) -> None:
        table.append(row)
        for logger in loggers:
            for key, value in row.items():
                if key != "step":
                    logger.log_scalar(key, value, step=row["step"])

    def save(step: int) -> None:
        save_checkpoint(ckpt_path, algo, meta, step, table.rows, sampler)

    try:
        t0 = time.perf_counter()
        train_loop(algo, buffer, exp, start, lambda n: evaluate(n).metrics, log, save)
        train_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        # the final evaluation also splits the goals by the dataset's region (seen_/unseen_)
        result = evaluate(exp.final_eval_goals, (task.goal_region, list(task.radius_range)))
        eval_s = time.perf_counter() - t0
        for logger in loggers:
            for key, value in result.metrics.items():
                logger.log_scalar(f"final_{key}", value, step=exp.steps)
    finally:
        for logger in loggers:
            if isinstance(logger, WandbLogger):
                logger.experiment.finish()
    title = f"{name}: success {result.metrics['success_rate']:.1%}"
    save_evaluation(result, run_dir / "eval", title=title)
    plot_training_curves(run_dir / "curves.png", table.rows, title=name)
    last_losses = next(
        (r for r in reversed(table.rows) if any(k.startswith("loss_") for k in r)), {}
    )
    results = {
        "run": name,
        "task": task.name,
        "algo": cfg.algo.name,
        "penalty": penalty,
        "seed": cfg.seed,
        "policy_head": cfg.algo.policy_head.name,
        "preprocess": Preprocess.from_config(cfg.preprocess).to_dict(),
        "steps": exp.steps,
        "resumed_from": start,
        "metrics": result.metrics,
        "final_losses": {k: v for k, v in last_losses.items() if k != "step"},
        "counts": count_stats,
        "timing": {"train_s_this_launch": train_s, "final_eval_s": eval_s},
        "device": str(device),
        "code_version": code_version(),
    }
    write_json(run_dir / "results.json", results)
    print(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in result.metrics.items()))
    return results


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="train")
def main(cfg: DictConfig) -> dict[str, Any]:
    """``python -m disa_iql.train`` / ``disa-train``."""
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode == RunMode.MULTIRUN:  # the launcher records a failed job; the summary
        return run(cfg, Path(hydra_cfg.runtime.output_dir))  # lists it with its message
    with reported_errors():
        return run(cfg, Path(hydra_cfg.runtime.output_dir))
