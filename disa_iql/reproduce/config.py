"""Structured config of the reproduction app (``conf/reproduce.yaml``, groups ``profile`` and
``study``; each study's options are its own schema, :mod:`disa_iql.study.registry`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class ProfileConfig:
    """How big the reproduction is: datasets, schedule (an ``experiment`` config) and seeds."""

    name: str = MISSING
    experiment: str = MISSING  # a config of conf/experiment (steps, evaluation schedule)
    episodes: int = MISSING  # episodes per dataset
    data_dir: str = MISSING  # datasets <data_dir>/<task> (reused if present)
    seeds: list[int] = MISSING
    algos: list[str] = MISSING  # configs of conf/algo, one per table column
    tasks: list[str] = field(default_factory=lambda: ["in_dist", "ood"])
    penalty: str = "count"  # the penalised algorithms' penalty (the paper's)
    results_dir: str = "results"  # each study's report in <results_dir>/<study name>/
    logger: str = "wandb_offline"  # a config of conf/logger
    train_overrides: list[str] = field(default_factory=list)  # appended to every training job
    # training overrides of single algo configs (a multirun of their own), e.g.
    # '+profile.algo_overrides.cql_fast=["algo.precision=fp32"]' on a CPU that emulates bf16
    # (README)
    algo_overrides: dict[str, list[str]] = field(default_factory=dict)
    # train each algorithm's seeds in one job, stacked (`seeds=[...]`; not CQL, which samples
    # inside its loss); whether it pays depends on the machine: `make bench` (BENCHMARKS.md)
    stack_seeds: bool = False
    # this profile's options of single studies, e.g. {ablation: {seeds: [0]}} (the command
    # line's study.* overrides still win)
    studies: dict[str, Any] = field(default_factory=dict)


@dataclass
class ReproduceConfig:
    profile: ProfileConfig = MISSING
    study: Any = MISSING  # the options of the study (group `study`, its own schema)
    runs_dir: str = "multirun/train"  # the run store: <runs_dir>/<task>/<tag>-<key>_seed<k>
    read_runs: list[str] = field(default_factory=lambda: ["results/runs"])  # read-only stores
    behavior_checkpoint: str | None = None  # None: the checkpoint shipped in the repository
    launcher: str = "parallel"  # a conf/hydra/launcher config: parallel, submitit, slurm, ray_local
    n_jobs: int = -1  # parallel (joblib) jobs; -1: one per CPU core
    report_only: bool = False  # no datasets, no training: the report from the finished runs
    dry_run: bool = False  # print the cells, the missing runs and the projected wall time
    bootstrap_samples: int = 10_000


def register_reproduce_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="reproduce_schema", node=ReproduceConfig)
    cs.store(group="profile", name="profile_schema", node=ProfileConfig)


register_reproduce_configs()
