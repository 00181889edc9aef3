"""Structured configs of the reproduction app (``conf/reproduce.yaml``, group ``profile``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from disa_iql.reproduce.attribution import SWITCH_NAMES
from disa_iql.train.calibrate import SCALE_KINDS

#: every penalty kind of the registry, `none` (alpha = 0) included
ALL_PENALTIES = ["none", "count", "tv", "kl", "chi2", "wasserstein"]


class What(Enum):
    tables = "tables"
    ablation = "ablation"
    baselines = "baselines"
    attribution = "attribution"
    shifts = "shifts"


@dataclass
class ProfileConfig:
    """How big the reproduction is: datasets, schedule (an ``experiment`` config) and seeds."""

    name: str = MISSING
    experiment: str = MISSING  # a config of conf/experiment (steps, evaluation schedule)
    episodes: int = MISSING  # episodes per dataset
    data_dir: str = MISSING  # datasets <data_dir>/in_dist and <data_dir>/ood (reused if present)
    seeds: list[int] = MISSING
    algos: list[str] = MISSING  # configs of conf/algo, one per table column
    tasks: list[str] = field(default_factory=lambda: ["in_dist", "ood"])
    penalty: str = "count"  # the penalised algorithms' penalty in the tables (the paper's)
    results_dir: str = "results"
    logger: str = "wandb_offline"  # a config of conf/logger
    train_overrides: list[str] = field(default_factory=list)  # appended to every training job
    # training overrides of single algo configs (a multirun of their own), e.g.
    # '+profile.algo_overrides.cql_fast=["algo.precision=fp32"]' on a CPU that emulates bf16
    # (README)
    algo_overrides: dict[str, list[str]] = field(default_factory=dict)
    # train each algorithm's seeds in one job, stacked (`seeds=[...]`; not CQL, which samples
    # inside its loss); whether it pays depends on the machine: `make bench` (BENCHMARKS.md)
    stack_seeds: bool = False
    ablation_algo: str = "disa_iql"  # a penalised algorithm: what=ablation sweeps its penalty
    ablation_task: str = "ood"
    ablation_penalties: list[str] = field(default_factory=lambda: list(ALL_PENALTIES))
    ablation_seeds: list[int] = MISSING
    # the penalty-scale study of what=ablation (disa_iql/reproduce/penalty_scale.py): nominal
    # scales (the count penalty's alpha_0; empty: no study), the kinds, and the reference
    # algorithm drawn as a band
    ablation_scales: list[float] = field(default_factory=list)
    scale_penalties: list[str] = field(default_factory=lambda: list(SCALE_KINDS))
    scale_reference: str = "iql"
    baseline_seeds: list[int] = field(default_factory=lambda: [0, 1])  # what=baselines
    # what=attribution (disa_iql/reproduce/attribution.py): [reference, penalised] algorithm,
    # tasks, seeds, the switches flipped one at a time, and whether to flip them from
    # `standard` too
    attribution_algos: list[str] = field(default_factory=lambda: ["iql", "disa_iql"])
    attribution_tasks: list[str] = field(default_factory=lambda: ["ood"])
    attribution_seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    attribution_switches: list[str] = field(default_factory=lambda: list(SWITCH_NAMES))
    attribution_reverse: bool = False
    # extra rows: `authors` plus these overrides, for the penalised algorithm only
    attribution_extra: list[list[str]] = field(default_factory=list)
    # what=shifts (disa_iql/reproduce/shifts.py): tasks, mildest shift first (profile.algos,
    # profile.seeds)
    shift_tasks: list[str] = field(default_factory=lambda: ["in_dist", "ood", "quarter", "radial"])


@dataclass
class ReproduceConfig:
    profile: ProfileConfig = MISSING
    what: What = What.tables
    runs_dir: str = "multirun/train"  # the grid's sweep dir is <runs_dir>/<profile.experiment>
    behavior_checkpoint: str | None = None  # None: the checkpoint shipped in the repository
    launcher: str = "parallel"  # a conf/hydra/launcher config: parallel, submitit, slurm, ray_local
    n_jobs: int = -1  # parallel (joblib) jobs; -1: one per CPU core
    report_only: bool = False  # skip steps 1 and 2: rebuild the report from finished runs
    bootstrap_samples: int = 10_000
    trajectory_episodes: int = 12  # episodes per panel of the trajectory figure


def register_reproduce_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="reproduce_schema", node=ReproduceConfig)
    cs.store(group="profile", name="profile_schema", node=ProfileConfig)


register_reproduce_configs()
