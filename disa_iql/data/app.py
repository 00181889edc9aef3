"""Hydra entry point of dataset generation (config ``conf/datasets.yaml``).

``python -m disa_iql.data generate dataset=ood behavior_source=scripted dataset.n_episodes=500``
``python -m disa_iql.data generate dataset=ood quality=medium_replay`` (-> data/ood-medium-replay;
the qualities: ``disa_iql.data.quality``)

Expected errors (a bad config value, an existing output path, a missing checkpoint) print one
line ``error: ...`` and exit with status 2; ``HYDRA_FULL_ERROR=1`` (or ``--debug``) shows the
traceback.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from disa_iql.data.generate import write_dataset
from disa_iql.data.info import format_summary
from disa_iql.data.layout import check_dataset_name
from disa_iql.data.quality import plan_dataset, quality_of
from disa_iql.errors import ConfigError, run_reporting_errors
from envs.goals import GOAL_REGIONS

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def check_config(cfg: DictConfig) -> None:
    """Raise ``ConfigError`` naming the key of the first value that cannot work."""
    check_dataset_name(cfg.dataset.name)
    if cfg.dataset.goal_region not in GOAL_REGIONS:
        raise ConfigError(
            f"dataset.goal_region={cfg.dataset.goal_region!r}: must be one of "
            f"{sorted(GOAL_REGIONS)}"
        )
    positive = {
        "dataset.n_episodes": cfg.dataset.n_episodes,
        "dataset.max_steps": cfg.dataset.max_steps,
        "num_envs": cfg.num_envs,
        "chunk_transitions": cfg.chunk_transitions,
        "threads": cfg.threads,
    }
    for key, value in positive.items():
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{key}={value!r}: must be a positive integer")
    quality_of(cfg)
    _check_noise(cfg.noise, "noise")
    _check_noise(cfg.medium.noise, "medium.noise")
    if not isinstance(cfg.medium.deterministic, bool):
        raise ConfigError(
            f"medium.deterministic={cfg.medium.deterministic!r}: must be true or false"
        )
    out_dir = Path(to_absolute_path(cfg.out_dir))
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"out_dir={cfg.out_dir}: {out_dir} is not a directory")


def _check_noise(noise: DictConfig, key: str) -> None:
    std, epsilon = noise.std, noise.epsilon
    if not isinstance(std, int | float) or not std >= 0:
        raise ConfigError(f"{key}.std={std!r}: must be a number >= 0")
    if not isinstance(epsilon, int | float) or not 0 <= epsilon <= 1:
        raise ConfigError(f"{key}.epsilon={epsilon!r}: must be a number in [0, 1]")


def run(cfg: DictConfig) -> dict:
    """Generate the dataset ``cfg.dataset`` of quality ``cfg.quality`` at
    ``out_dir/<dataset.name>[-<quality>]``; returns its metadata."""
    check_config(cfg)
    torch.set_num_threads(cfg.threads)
    plan = plan_dataset(cfg)
    path = Path(to_absolute_path(cfg.out_dir)) / plan.name
    metadata = write_dataset(
        path,
        plan.parts,
        plan.env_kwargs,
        plan.quality,
        num_envs=cfg.num_envs,
        seed=cfg.seed,
        chunk_transitions=cfg.chunk_transitions,
        overwrite=cfg.overwrite,
        progress=cfg.progress,
        name=plan.name,
    )
    print(format_summary(metadata))
    print(f"  wall time       {metadata['timing']['total_s']:.1f} s\n  written to      {path}")
    return metadata


@hydra.main(config_path=CONFIG_DIR, config_name="datasets", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_reporting_errors(lambda: run(cfg))
