"""Hydra entry point of dataset generation (config ``conf/datasets.yaml``).

``python -m disa_iql.data generate dataset=ood behavior_source=scripted dataset.n_episodes=500``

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

from disa_iql.data.generate import ExplorationNoise, generate_dataset
from disa_iql.data.info import format_summary
from disa_iql.data.layout import check_dataset_name
from disa_iql.data.policies import BehaviorSource, checkpoint_source, scripted_source
from disa_iql.errors import ConfigError, run_reporting_errors
from envs.goals import GOAL_REGIONS

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def behavior_from_config(cfg: DictConfig) -> BehaviorSource:
    """The ``behavior`` node (group ``behavior_source``) as a ``BehaviorSource``."""
    if cfg.kind == "checkpoint":
        path = Path(to_absolute_path(cfg.checkpoint))
        if not path.exists():
            raise ConfigError(
                f"behavior.checkpoint={cfg.checkpoint}: no behaviour checkpoint at {path}; train "
                "one (python -m disa_iql.behavior, export_dir=checkpoints/behavior), point "
                "behavior.checkpoint=PATH at one, or use the scripted controller "
                "(behavior_source=scripted)"
            )
        return checkpoint_source(path)
    if cfg.kind == "scripted":
        return scripted_source(action_mode=cfg.action_mode, gain=cfg.gain)
    raise ConfigError(
        f"behavior.kind={cfg.kind!r}: must be 'checkpoint' or 'scripted' "
        "(behavior_source=checkpoint or behavior_source=scripted)"
    )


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
    std, epsilon = cfg.noise.std, cfg.noise.epsilon
    if not isinstance(std, int | float) or not std >= 0:
        raise ConfigError(f"noise.std={std!r}: must be a number >= 0")
    if not isinstance(epsilon, int | float) or not 0 <= epsilon <= 1:
        raise ConfigError(f"noise.epsilon={epsilon!r}: must be a number in [0, 1]")
    out_dir = Path(to_absolute_path(cfg.out_dir))
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"out_dir={cfg.out_dir}: {out_dir} is not a directory")


def run(cfg: DictConfig) -> dict:
    """Generate the dataset ``cfg.dataset`` at ``out_dir/name``; returns its metadata."""
    check_config(cfg)
    torch.set_num_threads(cfg.threads)
    source = behavior_from_config(cfg.behavior)
    ds = cfg.dataset
    path = Path(to_absolute_path(cfg.out_dir)) / ds.name
    metadata = generate_dataset(
        path,
        source.make_policy,
        ds.n_episodes,
        {
            **source.env_kwargs,
            "goal_region": ds.goal_region,
            "max_steps": ds.max_steps,
            **({"radius_range": tuple(ds.radius_range)} if "radius_range" in ds else {}),
        },  # fmt: skip
        source.description,
        num_envs=cfg.num_envs,
        noise=ExplorationNoise(std=cfg.noise.std, epsilon=cfg.noise.epsilon),
        seed=cfg.seed,
        chunk_transitions=cfg.chunk_transitions,
        overwrite=cfg.overwrite,
        progress=cfg.progress,
        name=ds.name,
    )
    print(format_summary(metadata))
    print(f"  wall time       {metadata['timing']['total_s']:.1f} s\n  written to      {path}")
    return metadata


@hydra.main(config_path=CONFIG_DIR, config_name="datasets", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_reporting_errors(lambda: run(cfg))
