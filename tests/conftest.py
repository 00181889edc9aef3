"""Shared fixtures: the reference trajectories and small helpers."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from data_helpers import make_tiny_dataset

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


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a tiny read-only dataset (32 scripted episodes of at most 20 steps, full annulus).

    Shared by the whole session: open it with ``disa_iql.data.open_dataset`` (read-only) and
    never modify it; copy it first (``shutil.copytree``) to corrupt or rewrite it.
    """
    return make_tiny_dataset(tmp_path_factory.mktemp("datasets") / "tiny")
