"""Affine maps between env action units and the normalised box [-1, 1] used by policies."""

from __future__ import annotations

import torch


def action_to_unit(action: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Env action in [low, high] -> [-1, 1] (per dimension; shapes broadcast)."""
    return 2.0 * (action - low) / (high - low) - 1.0


def unit_to_action(unit: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """Normalised action in [-1, 1] -> env units [low, high]."""
    return low + 0.5 * (unit + 1.0) * (high - low)
