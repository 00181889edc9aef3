"""Goal regions of the task (docs/design.md section 3.5): annulus sectors around the start point."""

from __future__ import annotations

import math

import torch

from envs.errors import EnvInputError

#: Angle intervals [start, start + width) of each goal region, rad.
GOAL_REGIONS: dict[str, tuple[float, float]] = {
    "full": (0.0, 2.0 * math.pi),
    "left": (math.pi / 2, math.pi),  # x < 0
    "right": (-math.pi / 2, math.pi),  # x > 0
    "quarter": (math.pi / 2, math.pi / 2),  # x < 0, y > 0: one 90 degree sector (sector 1)
}
#: radii of the goal annulus, m (docs/design.md section 3.5)
RADIUS_RANGE: tuple[float, float] = (0.3, 0.8)
#: width of the evaluation sectors of :func:`goal_sector`, rad
SECTOR_WIDTH = math.pi / 2


def check_goal_region(region: str) -> str:
    """Return ``region`` or raise a ValueError listing the valid names."""
    if region not in GOAL_REGIONS:
        raise EnvInputError(f"unknown goal_region {region!r}; valid: {sorted(GOAL_REGIONS)}")
    return region


def check_radius_range(radius_range: tuple[float, float]) -> tuple[float, float]:
    """Return ``(low, high)`` as floats or raise a ValueError unless 0 <= low <= high < inf (m)."""
    lo, hi = float(radius_range[0]), float(radius_range[1])
    if not 0.0 <= lo <= hi < math.inf:
        raise EnvInputError(
            f"radius_range must satisfy 0 <= low <= high < inf (m), got {radius_range}"
        )
    return lo, hi


def sample_goals(
    n: int,
    region: str = "full",
    radius_range: tuple[float, float] = RADIUS_RANGE,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Sample ``n`` goals (x, y) in metres, [n, 2], radius and angle uniform in the region.

    Random numbers are drawn on the CPU in float64 so goals do not depend on the device.
    """
    start, width = GOAL_REGIONS[check_goal_region(region)]
    lo, hi = check_radius_range(radius_range)
    u = torch.rand(n, 2, generator=generator, dtype=torch.float64)
    radius = lo + (hi - lo) * u[:, 0]
    angle = start + width * u[:, 1]
    return torch.stack((radius * torch.cos(angle), radius * torch.sin(angle)), -1).to(dtype)


def goal_sector(goal: torch.Tensor) -> torch.Tensor:
    """The 90 degree sector of a goal [..., 2]: 0 for angles in [0, 90), 1 for [90, 180) (the
    ``quarter`` region), 2 for [180, 270), 3 for [270, 360) degrees; int64 [...]."""
    angle = torch.atan2(goal[..., 1], goal[..., 0]).remainder(2 * math.pi)
    return (angle // SECTOR_WIDTH).long().clamp_max(3)


def goal_half(goal: torch.Tensor) -> torch.Tensor:
    """Which half-plane a goal [..., 2] lies in: True for the left half (x < 0)."""
    return goal[..., 0] < 0


def in_goal_region(
    goal: torch.Tensor, region: str = "full", radius_range: tuple[float, float] = RADIUS_RANGE
) -> torch.Tensor:
    """Whether each goal [..., 2] (m) lies in ``region`` and ``radius_range``: the support of
    :func:`sample_goals` (boundaries included, 1e-6 m / rad of slack); bool [...]."""
    start, width = GOAL_REGIONS[check_goal_region(region)]
    lo, hi = check_radius_range(radius_range)
    goal = goal.double()
    radius = goal.norm(dim=-1)
    offset = (torch.atan2(goal[..., 1], goal[..., 0]) - start).remainder(2 * math.pi)
    in_angle = (offset <= width + 1e-6) | (offset >= 2 * math.pi - 1e-6)
    return in_angle & (radius >= lo - 1e-6) & (radius <= hi + 1e-6)
