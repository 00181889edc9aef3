"""Shared fixtures: the reference trajectories and small helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REFERENCE_FILE = (
    Path(__file__).resolve().parents[2] / "shared" / "reference" / "snake_reference.npz"
)


@pytest.fixture(scope="session")
def reference() -> dict[str, np.ndarray]:
    """Arrays of ../shared/reference/snake_reference.npz (skips if the file is absent)."""
    if not REFERENCE_FILE.exists():
        pytest.skip(f"reference trajectories not found at {REFERENCE_FILE}")
    with np.load(REFERENCE_FILE) as f:
        return {k: f[k] for k in f.files}
