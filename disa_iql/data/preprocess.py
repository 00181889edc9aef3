"""What a learner sees of a dataset: the preprocessing choices and their TorchRL transforms.

Three independent switches (``preprocess.*`` in the training config):

* ``observation``: ``standardize`` (``(o - mean) / std`` with the dataset's statistics of
  ``metadata.json``, TorchRL ``ObservationNorm``) or ``raw``. The same statistics are stored
  in every training checkpoint and applied by every evaluation policy
  (:func:`observation_norm`), so training and evaluation cannot disagree.
* ``reward`` (raw env reward r, dataset range [r_min, r_max], TorchRL ``RewardScaling``):
  ``minmax`` ``2 (r - r_min) / (r_max - r_min) - 1`` (to [-1, 1]: shifts every step by about
  -0.97); ``scale`` ``r / (r_max - r_min)`` (no shift: a step costs 0 to -0.02 and success is
  worth about +1, the sign of the living cost is kept); ``authors`` ``(r + 1) / 2`` (d3rlpy's
  ``MinMaxRewardScaler(minimum=-1, maximum=1)`` as the DiSA-IQL authors ran it: a positive
  living reward of about +0.4 and success about +25.5); ``authors_cql`` ``r / 50`` (the
  authors' CQL script); ``return_range`` ``1000 r / (R_max - R_min)`` (IQL's D4RL
  normalisation, Kostrikov et al. 2021, ``train_offline.py``: rewards scaled so that the
  dataset's episode returns span 1000; R_min, R_max are the smallest and largest undiscounted
  episode return, computed from the loaded data by
  :func:`~disa_iql.data.normalize.episode_returns`); ``raw``.
* ``time_limit``: ``truncation`` (a time-out is not terminal: the target bootstraps through
  it) or ``terminal`` (``next.terminated |= next.truncated``, as the authors' code does).

Actions are always mapped to [-1, 1] (:class:`~disa_iql.data.normalize.ActionNormalize`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import Compose, ObservationNorm, RewardScaling, Transform

from disa_iql.data.normalize import ActionNormalize, NormStats
from disa_iql.errors import ConfigError

OBSERVATION_MODES = ("standardize", "raw")
REWARD_MODES = ("scale", "minmax", "authors", "authors_cql", "return_range", "raw")
#: ``preprocess.reward=return_range``: the span of the dataset's episode returns after scaling
#: (IQL's D4RL normalisation, ``rewards * 1000 / (max_return - min_return)``)
RETURN_SPAN = 1000.0
TIME_LIMIT_MODES = ("truncation", "terminal")
#: the smallest observation std used for standardisation (a constant feature stays finite)
MIN_OBS_STD = 1e-6


@dataclass(frozen=True)
class Preprocess:
    """The preprocessing of one run (see the module docstring); validated on construction."""

    observation: str = "raw"
    reward: str = "scale"
    time_limit: str = "truncation"

    def __post_init__(self) -> None:
        for key, valid in (
            ("observation", OBSERVATION_MODES),
            ("reward", REWARD_MODES),
            ("time_limit", TIME_LIMIT_MODES),
        ):
            if getattr(self, key) not in valid:
                raise ValueError(
                    f"preprocess.{key}={getattr(self, key)!r} is not one of {', '.join(valid)}"
                )

    @classmethod
    def from_config(cls, cfg: Any) -> Preprocess:
        """From a (resolved) ``preprocess`` config node or dict; enums read by name."""
        return cls(**{k: getattr(cfg[k], "name", cfg[k]) for k in cls.__dataclass_fields__})

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def reward_affine(
    mode: str, r_min: float, r_max: float, return_range: tuple[float, float] | None = None
) -> tuple[float, float] | None:
    """``(scale, loc)`` of the reward map ``r * scale + loc`` of ``mode``; ``None`` for raw.

    ``[r_min, r_max]`` is the dataset's per-step reward range; ``return_range`` its
    ``(R_min, R_max)`` of undiscounted episode returns, needed by ``return_range`` only.
    """
    if mode == "return_range":
        if return_range is None:
            raise ValueError(
                "preprocess.reward=return_range needs the dataset's episode return range "
                "(OfflineDataset.episode_return_range)"
            )
        lo, hi = return_range
        if not hi - lo > 0:
            raise ConfigError(
                f"preprocess.reward=return_range scales rewards by {RETURN_SPAN:g} / (R_max - "
                f"R_min) of the dataset's episode returns, but every episode returns {hi:g} (the "
                "range is empty); use another reward mode, e.g. preprocess.reward=scale"
            )
        return RETURN_SPAN / (hi - lo), 0.0
    width = r_max - r_min
    if mode in ("minmax", "scale") and not width > 0:
        raise ValueError(f"reward range [{r_min}, {r_max}] is empty; use preprocess.reward=raw")
    return {
        "minmax": (2.0 / width, -1.0 - 2.0 * r_min / width),
        "scale": (1.0 / width, 0.0),
        "authors": (0.5, 0.5),
        "authors_cql": (1.0 / 50.0, 0.0),
        "raw": None,
    }[mode]


def observation_norm(stats: NormStats, keys: tuple = ("observation",)) -> ObservationNorm:
    """``(o - mean) / max(std, MIN_OBS_STD)`` on ``keys``, from the dataset statistics."""
    mean = torch.tensor(stats.obs_mean, dtype=torch.float32)
    std = torch.tensor(stats.obs_std, dtype=torch.float32).clamp_min(MIN_OBS_STD)
    return ObservationNorm(loc=mean, scale=std, in_keys=list(keys), standard_normal=True)


class TimeLimitAsTerminal(Transform):
    """``("next", "terminated") |= ("next", "truncated")``: time-outs end the bootstrap."""

    def __init__(self) -> None:
        keys = [("next", "terminated"), ("next", "truncated")]
        super().__init__(in_keys=keys, out_keys=[keys[0]])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        terminated, truncated = (tensordict.get(k) for k in self.in_keys)
        tensordict.set(self.out_keys[0], terminated | truncated)
        return tensordict

    _call = forward


def preprocess_transform(
    stats: NormStats,
    preprocess: Preprocess | None = None,
    return_range: tuple[float, float] | None = None,
) -> Compose:
    """The replay-buffer transform of ``preprocess`` (defaults: :class:`Preprocess`()):
    actions to [-1, 1], then reward, time limits and observations (both ``observation`` and
    ``("next", "observation")``). ``return_range``: the dataset's ``(R_min, R_max)`` of
    episode returns, for ``reward="return_range"`` (``OfflineDataset.normalizer`` passes it)."""
    prep = preprocess or Preprocess()
    parts: list[Transform] = [ActionNormalize(stats)]
    affine = reward_affine(prep.reward, stats.reward_min, stats.reward_max, return_range)
    if affine is not None:
        scale, loc = affine
        parts.append(RewardScaling(loc=loc, scale=scale, in_keys=[("next", "reward")]))
    if prep.time_limit == "terminal":
        parts.append(TimeLimitAsTerminal())
    if prep.observation == "standardize":
        parts.append(observation_norm(stats, ("observation", ("next", "observation"))))
    return Compose(*parts)
