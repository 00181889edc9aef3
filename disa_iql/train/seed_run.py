"""One seed's training run inside a job: its directory, records, algorithm, sampler, hooks.

A job trains one :class:`SeedRun` (``seed=<k>``) or several stacked into one vmapped
update (``seeds=[...]``, :mod:`disa_iql.algorithms.stacked`); either way every seed's run
directory, metrics, checkpoints and ``results.json`` are those of its single-seed run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.data import ReplayBuffer
from torchrl.record.loggers import Logger
from torchrl.record.loggers.wandb import WandbLogger

from disa_iql.algorithms import Algorithm, run_tag
from disa_iql.counts import VisitationCounter
from disa_iql.data import OfflineDataset, Preprocess
from disa_iql.evaluate import EvalResult, evaluate_policy, save_evaluation, summary_line
from disa_iql.policy import UnitActionPolicy
from disa_iql.runinfo import MetricsTable, code_version, replace_atomically, write_json
from disa_iql.train.checkpoint import (
    LATEST,
    RunMeta,
    build_algorithm,
    env_policy,
    restore,
    save_checkpoint,
)
from disa_iql.train.config import MATMUL_DTYPES, dataset_identity
from disa_iql.train.figures import plot_training_curves
from disa_iql.train.runkey import DATASET_KEY


def make_buffer(
    ds: OfflineDataset,
    algo: Algorithm,
    cfg: DictConfig,
    device: torch.device,
    sampler: torch.Generator,
) -> tuple[ReplayBuffer, dict[str, Any]]:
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
    # the transform built above, from the full dataset: the selected columns may lack what a
    # mode reads once at build time (the episode returns of preprocess.reward=return_range)
    buffer = on_device.replay_buffer(
        cfg.experiment.batch_size, generator=sampler, normalize=False, transform=transform
    )
    return buffer, info


def warn_emulated_bf16(algo: Algorithm) -> None:
    """Print a warning when a run's bf16 matmuls run on the fp32 kernels (emulated)."""
    if algo.emulating_bf16:
        asked = algo.bf16_settings
        print(
            f"warning: {' and '.join(asked)} = bf16, and its bf16 GEMMs run on the fp32 "
            "kernels (the same arithmetic, disa_iql/precision.py; automatic on a CPU "
            "without bf16 instructions: no AMX or AVX512-BF16), so bf16 is slower here than "
            f"fp32, 1-2x (BENCHMARKS.md); set {'=fp32 '.join(asked)}=fp32 to run in fp32 (a "
            "different run config)"
        )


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


@dataclass
class SeedRun:
    """One seed's run: built fresh (weights from ``torch.manual_seed(cfg.seed)``, sampler
    seeded with it), its checkpoint ``state`` restored by :meth:`restore`."""

    cfg: DictConfig
    run_dir: Path
    config: dict[str, Any]  # resolved
    meta: RunMeta
    algo: Algorithm
    sampler: torch.Generator
    buffer: ReplayBuffer
    count_stats: dict[str, Any]
    device: torch.device
    state: dict[str, Any] | None = None  # the checkpoint to continue from
    table: MetricsTable = field(init=False)
    loggers: list[Logger] = field(init=False)
    policy: UnitActionPolicy = field(init=False)

    @classmethod
    def build(
        cls,
        cfg: DictConfig,
        run_dir: Path,
        config: dict[str, Any],
        ds: OfflineDataset,
        device: torch.device,
        state: dict[str, Any] | None,
    ) -> SeedRun:
        """Write the run's config records (``config.json`` with the dataset's identity) and
        build its algorithm, sampler and buffer."""
        run_dir.mkdir(parents=True, exist_ok=True)
        replace_atomically(run_dir / "config.yaml", lambda tmp: OmegaConf.save(config, tmp))
        write_json(run_dir / "config.json", {**config, DATASET_KEY: dataset_identity(ds.metadata)})
        write_json(run_dir / "code_version.json", {"code_version": code_version()})
        torch.manual_seed(cfg.seed)
        meta = RunMeta.from_dataset(config, ds)
        algo = build_algorithm(meta, device)
        algo.matmul_dtype = MATMUL_DTYPES[cfg.experiment.precision]
        warn_emulated_bf16(algo)
        sampler = torch.Generator(device=device).manual_seed(cfg.seed)
        buffer, count_stats = make_buffer(ds, algo, cfg, device, sampler)
        return cls(cfg, run_dir, config, meta, algo, sampler, buffer, count_stats, device, state)

    def __post_init__(self) -> None:
        self.table = MetricsTable(self.run_dir / "metrics.csv")
        self.loggers = make_loggers(self.cfg, self.run_dir, self.name, self.config)
        self.policy = env_policy(self.algo, self.meta, self.device)

    @property
    def name(self) -> str:
        """``<task>_<algo>[_<penalty>]_seed<seed>``: the run's wandb and results name."""
        tag = run_tag(self.cfg.algo.name, self.penalty)
        return f"{self.cfg.task.name}_{tag}_seed{self.cfg.seed}"

    @property
    def penalty(self) -> str | None:
        return self.config["algo"].get("penalty", {}).get("name")

    @property
    def start(self) -> int:
        """The step this launch starts after (0: a fresh run)."""
        return 0 if self.state is None else int(self.state["step"])

    def restore(self) -> None:
        """Load the checkpoint ``state`` (weights, optimiser, RNG, metric rows), if any."""
        if self.state is not None:
            restore(self.algo, self.state, self.sampler, Path(self.state["path"]))
            self.table.rows = list(self.state["metrics"])
            print(f"resuming {self.run_dir} from step {self.start}")

    def evaluate(self, n_goals: int, seen: tuple | None = None) -> EvalResult:
        task, exp = self.cfg.task, self.cfg.experiment
        return evaluate_policy(
            self.policy,
            task.action_mode,
            n_goals,
            max_steps=exp.eval_max_steps,
            device=self.device,
            goal_region=task.eval_goal_region,
            radius_range=tuple(task.eval_radius_range),
            per_sector=task.per_sector,
            seen=seen,
        )

    def eval_metrics(self, n_goals: int) -> dict[str, float]:
        """The periodic evaluation's metrics (the training loop's ``evaluate``)."""
        return self.evaluate(n_goals).metrics

    def log(self, row: dict[str, Any]) -> None:
        self.table.append(row)
        for logger in self.loggers:
            for key, value in row.items():
                if key != "step":
                    logger.log_scalar(key, value, step=row["step"])

    def save(self, step: int) -> None:
        path = self.run_dir / "checkpoints" / LATEST
        save_checkpoint(path, self.algo, self.meta, step, self.table.rows, self.sampler)

    def final_evaluation(self) -> tuple[EvalResult, float]:
        """The final evaluation (its goals also split by the dataset's region: ``seen_`` /
        ``unseen_``), logged; with its wall time in seconds."""
        task, exp = self.cfg.task, self.cfg.experiment
        t0 = time.perf_counter()
        result = self.evaluate(exp.final_eval_goals, (task.goal_region, list(task.radius_range)))
        eval_s = time.perf_counter() - t0
        for logger in self.loggers:
            for key, value in result.metrics.items():
                logger.log_scalar(f"final_{key}", value, step=exp.steps)
        return result, eval_s

    def close_loggers(self) -> None:
        for logger in self.loggers:
            if isinstance(logger, WandbLogger):
                logger.experiment.finish()

    def write_results(
        self, result: EvalResult, timing: dict[str, float], stacked: list[int] | None
    ) -> dict[str, Any]:
        """The evaluation files, the figures (``experiment.figures``) and ``results.json``;
        returns the results."""
        cfg, name = self.cfg, self.name
        figures = cfg.experiment.figures
        title = f"{name}: success {result.metrics['success_rate']:.1%}"
        save_evaluation(result, self.run_dir / "eval", title=title, figure=figures)
        if figures:
            plot_training_curves(self.run_dir / "curves.png", self.table.rows, title=name)
        last_losses = next(
            (r for r in reversed(self.table.rows) if any(k.startswith("loss_") for k in r)), {}
        )
        results = {
            "run": name,
            "task": cfg.task.name,
            "algo": cfg.algo.name,
            "penalty": self.penalty,
            "seed": cfg.seed,
            "policy_head": cfg.algo.policy_head.name,
            "preprocess": Preprocess.from_config(cfg.preprocess).to_dict(),
            "steps": cfg.experiment.steps,
            "resumed_from": self.start,
            DATASET_KEY: self.meta.dataset,
            "metrics": result.metrics,
            "final_losses": {k: v for k, v in last_losses.items() if k != "step"},
            "counts": self.count_stats,
            "timing": timing,
            "device": str(self.device),
            "code_version": code_version(),
        }
        if self.algo.asks_bf16:
            results["bf16_gemms"] = "fp32 kernels" if self.algo.emulating_bf16 else "native"
        if stacked:
            results["stacked_seeds"] = stacked  # trained in one job with these seeds
        write_json(self.run_dir / "results.json", results)
        print(f"{name}: {summary_line(result.metrics)} ({self.run_dir / 'results.json'})")
        return results
