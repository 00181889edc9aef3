"""Offline datasets (docs/design.md section 4): generation, read-only access, validation,
normalisation.

>>> from disa_iql.data import open_dataset
>>> ds = open_dataset("data/in_dist")            # validated, read-only
>>> rb = ds.replay_buffer(batch_size=256)        # TensorDictReplayBuffer, preprocessed samples
>>> batch = rb.sample()                          # actions in [-1, 1], rewards / (r_max - r_min),
...                                              # standardised observations (Preprocess())

Generation: ``python -m disa_iql.data generate dataset=<name> [quality=<quality>]`` (``app``);
the D4RL qualities expert (default), medium, medium-replay and medium-expert are in ``quality``;
every dataset is written by ``generate.write_dataset`` from one or more parts.
"""

from disa_iql.data.generate import (
    ExplorationNoise,
    Part,
    collect,
    generate_dataset,
    rollout_part,
    rows_part,
    write_dataset,
)
from disa_iql.data.info import (
    episode_summary,
    format_comparison,
    format_summary,
    plot_goal_coverage,
    plot_returns,
)
from disa_iql.data.layout import FIELDS, KEYS, METADATA_FILE, DatasetError, DatasetExistsError
from disa_iql.data.normalize import (
    ACTION_CLIP,
    ActionNormalize,
    NormStats,
    denormalize_action,
    episode_returns,
    normalize_action,
    normalize_reward,
)
from disa_iql.data.policies import BehaviorSource, checkpoint_source, scripted_source
from disa_iql.data.preprocess import (
    Preprocess,
    TimeLimitAsTerminal,
    observation_norm,
    preprocess_transform,
)
from disa_iql.data.storage import OfflineDataset, ReadOnlyTensorStorage, open_dataset
from disa_iql.data.validate import check_arrays, check_contents, read_metadata

__all__ = [
    "ACTION_CLIP",
    "ActionNormalize",
    "FIELDS",
    "KEYS",
    "METADATA_FILE",
    "BehaviorSource",
    "DatasetError",
    "DatasetExistsError",
    "ExplorationNoise",
    "NormStats",
    "OfflineDataset",
    "Part",
    "Preprocess",
    "ReadOnlyTensorStorage",
    "TimeLimitAsTerminal",
    "check_arrays",
    "check_contents",
    "checkpoint_source",
    "collect",
    "denormalize_action",
    "episode_returns",
    "episode_summary",
    "format_comparison",
    "format_summary",
    "generate_dataset",
    "normalize_action",
    "normalize_reward",
    "observation_norm",
    "open_dataset",
    "plot_goal_coverage",
    "plot_returns",
    "preprocess_transform",
    "read_metadata",
    "rollout_part",
    "rows_part",
    "scripted_source",
    "write_dataset",
]
