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
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.size == 0 or b.size == 0:
        raise ValueError("bootstrap_diff needs at least one value on each side")
    rng = np.random.default_rng(seed)
    diffs = (rng.choice(a, size=(samples, a.size)).mean(axis=1)
             - rng.choice(b, size=(samples, b.size)).mean(axis=1))  # fmt: skip
    tail = 100 * (1 - level) / 2
    low, high = np.percentile(diffs, [tail, 100 - tail])
    return Estimate(float(a.mean() - b.mean()), float(low), float(high), min(a.size, b.size))
