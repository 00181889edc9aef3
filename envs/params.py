"""Physical and MDP constants of the soft snake model (docs/design.md section 2)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Per-block side signs of channels 1 and 2 (12 blocks, block 0 at arc length s = 0).
SIGMA1_BLOCKS = (1, 0, 0, -1, -1, 0, 0, 1, 1, 0, 0, -1)
SIGMA2_BLOCKS = (0, 1, 1, 0, 0, -1, -1, 0, 0, 1, 1, 0)


@dataclass(frozen=True)
class SnakeParams:
    """Constants of the slithering model (SI units).

    Attributes:
        length: body length L, m.
        n_elements: number of body elements N (a multiple of 12: 12 blocks).
        density: linear density rho, kg/m.
        gravity: g, m/s^2.
        mu_forward: tangential (forward) friction coefficient mu_f.
        mu_transverse: normal (transverse) friction coefficient mu_t.
        amplitude: wave amplitude A, 1/m (curvature units, K_b = 1).
        period: actuation period T, s (one RL step).
        n_substeps: integration substeps per RL step; dt = period / n_substeps.
        bias_gain: ell, curvature per unit of bias action, 1/m.
        goal_tolerance: success radius around the goal, m.
        initial_heading: mean tangent angle Theta at reset, rad.
    """

    length: float = 0.5
    n_elements: int = 48
    density: float = 1.0
    gravity: float = 9.8
    mu_forward: float = 1.0
    mu_transverse: float = 1.5
    amplitude: float = 8.0
    period: float = 1.0
    n_substeps: int = 20
    bias_gain: float = 8.0
    goal_tolerance: float = 0.03
    initial_heading: float = 0.07

    def __post_init__(self) -> None:
        if self.n_elements % len(SIGMA1_BLOCKS):
            raise ValueError(f"n_elements must be a multiple of 12, got {self.n_elements}")

    @property
    def h(self) -> float:
        """Element length L / N, m."""
        return self.length / self.n_elements

    @property
    def dt(self) -> float:
        """Substep length, s."""
        return self.period / self.n_substeps

    @property
    def omega(self) -> float:
        """Wave angular frequency 2 pi / T, rad/s."""
        return 2.0 * math.pi / self.period

    def channel_signs(self) -> np.ndarray:
        """Side sign of each channel on each element, float64 [4, N] (channels 3, 4 = -1, -2)."""
        per_block = self.n_elements // len(SIGMA1_BLOCKS)
        s1 = np.repeat(np.asarray(SIGMA1_BLOCKS, dtype=np.float64), per_block)
        s2 = np.repeat(np.asarray(SIGMA2_BLOCKS, dtype=np.float64), per_block)
        return np.stack([s1, s2, -s1, -s2])

    def antiderivative_matrix(self) -> np.ndarray:
        """Matrix M [N, N] with I0[f] = f @ M: mean-zero running integral h*cumsum(f) - mean."""
        n = self.n_elements
        upper = np.triu(np.ones((n, n)))  # upper[j, i] = 1 if j <= i
        return self.h * (upper - upper.mean(axis=1, keepdims=True))
