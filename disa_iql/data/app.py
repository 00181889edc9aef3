"""Hydra entry point of dataset generation (config ``conf/datasets.yaml``).

``python -m disa_iql.data generate dataset=ood behavior_source=scripted dataset.n_episodes=500``
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from disa_iql.data.generate import ExplorationNoise, generate_dataset
from disa_iql.data.info import format_summary
from disa_iql.data.policies import BehaviorSource, checkpoint_source, scripted_source

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")


def behavior_from_config(cfg: DictConfig) -> BehaviorSource:
    """The ``behavior`` node (group ``behavior_source``) as a ``BehaviorSource``."""
    if cfg.kind == "checkpoint":
        return checkpoint_source(to_absolute_path(cfg.checkpoint))
    if cfg.kind == "scripted":
        return scripted_source(action_mode=cfg.action_mode, gain=cfg.gain)
    raise ValueError(f"behavior.kind must be 'checkpoint' or 'scripted', got {cfg.kind!r}")


def run(cfg: DictConfig) -> dict:
    """Generate the dataset ``cfg.dataset`` at ``out_dir/name``; returns its metadata."""
    torch.set_num_threads(cfg.threads)
    source = behavior_from_config(cfg.behavior)
    ds = cfg.dataset
    path = Path(to_absolute_path(cfg.out_dir)) / ds.name
    metadata = generate_dataset(
        path,
        source.make_policy,
        ds.n_episodes,
        {**source.env_kwargs, "goal_region": ds.goal_region, "max_steps": ds.max_steps},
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
    run(cfg)
