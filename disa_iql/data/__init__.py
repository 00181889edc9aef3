"""Offline datasets (DESIGN.md 3): generation, read-only access, validation, normalisation.

>>> from disa_iql.data import open_dataset
>>> ds = open_dataset("data/in_dist")            # validated, read-only
>>> rb = ds.replay_buffer(batch_size=256)        # TensorDictReplayBuffer, normalised samples
>>> batch = rb.sample()                          # action, next/reward in [-1, 1]
"""

from disa_iql.data.generate import ExplorationNoise, collect, generate_dataset
from disa_iql.data.info import episode_summary, format_summary, plot_goal_coverage
from disa_iql.data.layout import FIELDS, KEYS, METADATA_FILE, DatasetError
from disa_iql.data.normalize import (
    ACTION_CLIP,
    NormalizeTransform,
    NormStats,
    denormalize_action,
    normalize_action,
    normalize_reward,
)
from disa_iql.data.policies import BehaviorSource, checkpoint_source, scripted_source
from disa_iql.data.storage import OfflineDataset, ReadOnlyTensorStorage, open_dataset
from disa_iql.data.validate import check_arrays, check_contents, read_metadata

__all__ = [
    "ACTION_CLIP",
    "FIELDS",
    "KEYS",
    "METADATA_FILE",
    "BehaviorSource",
    "DatasetError",
    "ExplorationNoise",
    "NormStats",
    "NormalizeTransform",
    "OfflineDataset",
    "ReadOnlyTensorStorage",
    "check_arrays",
    "check_contents",
    "checkpoint_source",
    "collect",
    "denormalize_action",
    "episode_summary",
    "format_summary",
    "generate_dataset",
    "normalize_action",
    "normalize_reward",
    "open_dataset",
    "plot_goal_coverage",
    "read_metadata",
    "scripted_source",
]
