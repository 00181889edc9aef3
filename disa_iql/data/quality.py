"""Dataset qualities after D4RL (Fu et al. 2020): which episodes a dataset holds.

The config group ``quality`` (``conf/quality/``, default ``expert``) names one of
:data:`QUALITIES`; a quality is a sequence of sources (:data:`SOURCES`), each giving one
``generate.Part``, written in turn into one dataset by ``generate.write_dataset``:

- ``expert``: the behaviour policy ``behavior``, deterministic, plus ``noise``; dataset
  ``<dataset.name>`` (the datasets of before qualities existed).
- ``medium``: the medium checkpoint, actions sampled from its policy, no noise;
  ``<dataset.name>-medium``.
- ``medium-replay``: the medium run's replay, every episode with its goal in the dataset's
  region; ``<dataset.name>-medium-replay``.
- ``medium-expert``: ``n // 2`` medium, then ``n - n // 2`` expert episodes;
  ``<dataset.name>-medium-expert``.

Bad input (an unknown quality, a missing medium checkpoint or replay, a replay with no episode
in the region) is a one-line ``ConfigError`` naming the key and the fix.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig
from tensordict import TensorDict, TensorDictBase

from disa_iql.behavior.checkpoint import META
from disa_iql.behavior.replay import ARRAYS, MANIFEST, load_replay
from disa_iql.data.generate import (
    ExplorationNoise,
    Part,
    rollout_part,
    rows_part,
    source_identity,
)
from disa_iql.data.policies import behavior_from_config, checkpoint_source
from disa_iql.errors import ConfigError
from envs.goals import RADIUS_RANGE, in_goal_region
from envs.soft_snake import OBS_DIMS

MEDIUM_FIX = (
    "train and export one (python -m disa_iql.behavior behavior=sac_ber_medium "
    "export_dir=checkpoints/behavior/medium) or point medium.checkpoint=PATH at one"
)
#: what ``metadata["quality"]["note"]`` says of a medium-replay dataset
REPLAY_NOTE = (
    "dataset.n_episodes is ignored: every replay episode whose goal lies in the dataset's "
    "region is kept"
)


@dataclass(frozen=True)
class Quality:
    """A D4RL dataset family: its ``name`` and the :data:`SOURCES` of its parts, in order.

    ``sized``: whether ``dataset.n_episodes`` sets the size (split evenly over the parts, the
    last taking the remainder); a replay's size is what the region keeps.
    """

    name: str
    sources: tuple[str, ...]
    sized: bool = True

    @property
    def suffix(self) -> str:
        """Appended to ``dataset.name``: ``""`` for expert (the datasets of before), else
        ``-<name>``."""
        return "" if self.name == "expert" else f"-{self.name}"

    def episode_counts(self, n_episodes: int) -> list[int]:
        """Episodes of each part: ``n // k`` each, the last part ``n - (k - 1) (n // k)``."""
        k = len(self.sources)
        share = n_episodes // k
        return [share] * (k - 1) + [n_episodes - share * (k - 1)]


#: quality name (``quality.name``, D4RL's) -> its parts
QUALITIES: dict[str, Quality] = {
    q.name: q
    for q in (
        Quality("expert", ("expert",)),
        Quality("medium", ("medium",)),
        Quality("medium-replay", ("medium_replay",), sized=False),
        Quality("medium-expert", ("medium", "expert")),
    )
}
#: the config group's options (conf/quality/<option>.yaml), for the messages
OPTIONS = "quality=expert|medium|medium_replay|medium_expert"


@dataclass
class DatasetPlan:
    """What ``write_dataset`` gets: the dataset's ``name``, its ``parts``, the env settings
    ``env_kwargs`` and the ``quality`` block of its metadata (without ``parts``)."""

    name: str
    parts: list[Part]
    env_kwargs: dict
    quality: dict


def quality_of(cfg: DictConfig) -> Quality:
    """The :class:`Quality` that ``cfg.quality`` names; else a ``ConfigError`` listing them."""
    node = cfg.get("quality")
    if node is None:  # the group is optional: an unknown option composes to nothing
        choice = (
            HydraConfig.get().runtime.choices.get("quality") if HydraConfig.initialized() else None
        )
        raise ConfigError(
            f"quality={choice or '?'}: no such dataset quality (conf/quality/); choose {OPTIONS}"
        )
    if node.get("name") not in QUALITIES:
        raise ConfigError(
            f"quality.name={node.get('name')!r}: unknown dataset quality; valid: "
            f"{', '.join(QUALITIES)} (choose with {OPTIONS})"
        )
    return QUALITIES[node.name]


def dataset_env(cfg: DictConfig, source_env: dict) -> dict:
    """The dataset's env settings: the source's (``action_mode``, ...), then the dataset
    config's ``goal_region``, ``max_steps`` and ``radius_range`` (m) if it sets one."""
    ds = cfg.dataset
    return {
        **source_env,
        "goal_region": ds.goal_region,
        "max_steps": ds.max_steps,
        **({"radius_range": tuple(ds.radius_range)} if "radius_range" in ds else {}),
    }


def _medium_dir(cfg: DictConfig) -> Path:
    """``medium.checkpoint`` as a path holding a behaviour checkpoint; else ``ConfigError``."""
    path = Path(to_absolute_path(cfg.medium.checkpoint))
    if not (path / META).is_file():
        raise ConfigError(
            f"medium.checkpoint={cfg.medium.checkpoint}: no medium behaviour checkpoint at "
            f"{path} ({META} missing); {MEDIUM_FIX}"
        )
    return path


def _expert(cfg: DictConfig, n_episodes: int) -> Part:
    """The behaviour policy ``cfg.behavior``: deterministic actions plus ``cfg.noise``."""
    source = behavior_from_config(cfg.behavior)
    noise = ExplorationNoise(std=cfg.noise.std, epsilon=cfg.noise.epsilon)
    return rollout_part(
        "expert",
        source.make_policy,
        n_episodes,
        source.description,
        source.env_kwargs,
        noise,
        {"deterministic": True},
    )


def _medium(cfg: DictConfig, n_episodes: int) -> Part:
    """The medium checkpoint ``medium.checkpoint``: actions sampled from its TanhNormal
    head (``medium.deterministic=false``) plus ``medium.noise`` (0 by default)."""
    deterministic = bool(cfg.medium.deterministic)
    source = checkpoint_source(_medium_dir(cfg), deterministic=deterministic)
    noise = ExplorationNoise(std=cfg.medium.noise.std, epsilon=cfg.medium.noise.epsilon)
    return rollout_part(
        "medium",
        source.make_policy,
        n_episodes,
        source.description,
        source.env_kwargs,
        noise,
        {"deterministic": deterministic},
    )


def episodes_in_region(
    rows: TensorDictBase, region: str, radius_range: tuple[float, float]
) -> tuple[TensorDict, dict]:
    """The whole episodes of ``rows`` whose goal lies in ``region`` / ``radius_range`` (m).

    ``rows`` [N]: the layout's keys, each episode's rows contiguous (a behaviour replay).
    Returns the kept rows [M], episode ids renumbered 0.. in their order, and the counts
    ``episodes_total`` (whole episodes), ``episodes_kept`` and ``episodes_incomplete``
    (dropped: steps not 0..L-1 with done on the last only, e.g. a start overwritten in a
    full buffer).
    """
    episode, step = rows.get("episode"), rows.get("step")
    done = rows.get(("next", "done"))[:, 0]
    _, inverse, counts = torch.unique_consecutive(episode, return_inverse=True, return_counts=True)
    first = torch.cumsum(counts, 0) - counts
    position = torch.arange(len(rows)) - first[inverse]
    bad_row = (step != position) | (done != (position == counts[inverse] - 1))
    whole = torch.zeros(len(counts), dtype=torch.int64).index_add_(0, inverse, bad_row.long()) == 0
    inside = in_goal_region(rows.get("goal")[first], region, radius_range)
    keep = whole & inside
    kept = rows[keep[inverse]].to_tensordict()
    kept.set("episode", torch.unique_consecutive(kept.get("episode"), return_inverse=True)[1])
    return kept, {
        "episodes_total": int(whole.sum()),
        "episodes_kept": int(keep.sum()),
        "episodes_incomplete": int((~whole).sum()),
        "transitions_kept": len(kept),
    }


def _medium_replay(cfg: DictConfig, n_episodes: int) -> Part:
    """The episodes of the replay at ``medium.checkpoint`` whose goal lies in the dataset's
    region, all of them (``n_episodes`` is ignored)."""
    del n_episodes
    path = _medium_dir(cfg)
    if not (path / MANIFEST).is_file():
        raise ConfigError(
            f"medium.checkpoint={cfg.medium.checkpoint}: no behaviour replay at {path} "
            f"({MANIFEST} + {ARRAYS}/ missing; the medium run of behavior=sac_ber_medium saves "
            f"it beside the checkpoint); {MEDIUM_FIX}"
        )
    checkpoint = checkpoint_source(path)
    env = dataset_env(cfg, checkpoint.env_kwargs)
    region, radii = env["goal_region"], tuple(env.get("radius_range", RADIUS_RANGE))
    rows, manifest = load_replay(path)
    obs_dim = OBS_DIMS[env.get("action_mode", "paper")]
    if rows.get("observation").shape[-1] != obs_dim:
        raise ConfigError(
            f"medium.checkpoint={cfg.medium.checkpoint}: the replay's observations have "
            f"{rows.get('observation').shape[-1]} entries, its checkpoint's env {obs_dim}; "
            "re-export the medium run"
        )
    kept, counts = episodes_in_region(rows, region, radii)
    if counts["episodes_kept"] == 0:
        raise ConfigError(
            f"dataset.goal_region={region!r}, radii {list(radii)} m: none of the "
            f"{counts['episodes_total']} episodes of the replay at {path} has its goal there; "
            "choose another dataset= (or dataset.radius_range) or a replay covering it"
        )
    longest = int(kept.get("step").max()) + 1
    if longest > env["max_steps"]:
        raise ConfigError(
            f"dataset.max_steps={env['max_steps']}: the replay's episodes run up to {longest} "
            f"steps; set dataset.max_steps={longest} or more (the behaviour run's limit)"
        )
    source = {
        "kind": "replay",
        "path": str(path),
        "replay_env_steps": manifest.get("env_steps"),
        **counts,
        "checkpoint": source_identity(checkpoint.description),
    }
    behavior = {"kind": "replay", "path": str(path / ARRAYS), "sha256": None}
    return rows_part("medium_replay", kept, behavior, checkpoint.env_kwargs, source)


#: part source name -> builder ``(cfg, n_episodes) -> Part``
SOURCES: dict[str, Callable[[DictConfig, int], Part]] = {
    "expert": _expert,
    "medium": _medium,
    "medium_replay": _medium_replay,
}


def plan_dataset(cfg: DictConfig) -> DatasetPlan:
    """The dataset that ``cfg`` (``conf/datasets.yaml``) asks for: name, parts, env settings.

    Loads the checkpoints (and a replay) it needs; raises ``ConfigError`` for a bad quality,
    a missing source, parts whose env settings differ, or too few episodes for the parts.
    """
    quality = quality_of(cfg)
    n_episodes = cfg.dataset.n_episodes
    counts = quality.episode_counts(n_episodes)
    if quality.sized and min(counts) < 1:
        raise ConfigError(
            f"dataset.n_episodes={n_episodes}: quality {quality.name} has "
            f"{len(counts)} parts and needs at least {len(counts)} episodes"
        )
    parts = [SOURCES[s](cfg, n) for s, n in zip(quality.sources, counts, strict=True)]
    envs = [p.env_kwargs for p in parts]
    if any(e != envs[0] for e in envs):
        raise ConfigError(
            f"quality={quality.name}: its parts need different env settings "
            f"({', '.join(f'{p.name} {p.env_kwargs}' for p in parts)}); point medium.checkpoint "
            "and behavior.checkpoint at policies of one action mode"
        )
    block = {"name": quality.name, "n_episodes_requested": n_episodes if quality.sized else None}
    if not quality.sized:
        block["note"] = REPLAY_NOTE
    return DatasetPlan(cfg.dataset.name + quality.suffix, parts, dataset_env(cfg, envs[0]), block)
