"""Mean and percentile-bootstrap confidence interval over seeds."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Estimate:
    """Mean over seeds with a ``level`` confidence interval [low, high]; ``n`` seeds."""

    mean: float
    low: float
    high: float
    n: int


def bootstrap_ci(
    values: np.ndarray, samples: int = 10_000, level: float = 0.95, seed: int = 0
) -> Estimate:
    """Percentile bootstrap of the mean of ``values`` [n] (one value per seed).

    With few seeds the interval is coarse (3 seeds: at most 10 distinct resampled means) and
    never wider than [min, max]; one seed gives a zero-width interval.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        raise ValueError("bootstrap_ci needs at least one value")
    if not np.isfinite(values).all():
        raise ValueError(f"bootstrap_ci got non-finite values: {values.tolist()}")
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(samples, values.size), replace=True).mean(axis=1)
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return Estimate(float(values.mean()), float(low), float(high), int(values.size))


def bootstrap_diff(
    a: np.ndarray, b: np.ndarray, samples: int = 10_000, level: float = 0.95, seed: int = 0
) -> Estimate:
    """Percentile bootstrap of ``mean(a) - mean(b)`` for independent samples (seeds of two
    settings), each resampled with replacement; ``n`` is ``min(len(a), len(b))``."""
    return bootstrap_contrast([a, b], [1.0, -1.0], samples, level, seed)


def bootstrap_contrast(
    groups: list[np.ndarray],
    weights: list[float],
    samples: int = 10_000,
    level: float = 0.95,
    seed: int = 0,
) -> Estimate:
    """Percentile bootstrap of ``sum_k weights[k] mean(groups[k])`` for independent groups
    (seeds of different settings), each resampled with replacement; e.g. a difference of
    differences (DiSA - IQL in one row minus DiSA - IQL in another) with weights
    ``[1, -1, -1, 1]``. ``n`` is the smallest group's size."""
    groups = [np.asarray(g, dtype=np.float64) for g in groups]
    if any(g.size == 0 for g in groups):
        raise ValueError("bootstrap_contrast needs at least one value in every group")
    rng = np.random.default_rng(seed)
    stats = sum(
        w * rng.choice(g, size=(samples, g.size)).mean(axis=1)
        for g, w in zip(groups, weights, strict=True)
    )
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(stats, [tail, 100 - tail])
    mean = sum(w * g.mean() for g, w in zip(groups, weights, strict=True))
    return Estimate(float(mean), float(low), float(high), min(g.size for g in groups))
