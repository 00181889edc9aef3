"""Shared fixtures: the reference trajectories and small helpers."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import make_tiny_dataset

#: the reference trajectories of the authors' simulator (shipped: tests/data/snake_reference.npz,
#: described in tests/data/snake_reference.md); $SNAKE_REFERENCE overrides the file
REFERENCE_FILE = Path(
    os.environ.get(
        "SNAKE_REFERENCE", Path(__file__).resolve().parent / "data" / "snake_reference.npz"
    )
)

# Tests check behaviour, not speed: one intra-op thread keeps small-tensor work fast even when
# other processes load the cores (two threads can then be several times slower).
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def reference() -> dict[str, np.ndarray]:
    """Arrays of the reference file (skips if $SNAKE_REFERENCE names a missing file)."""
    if not REFERENCE_FILE.exists():
        pytest.skip(
            f"reference trajectories not found at {REFERENCE_FILE} "
            "(set SNAKE_REFERENCE=/path/to/snake_reference.npz)"
        )
    with np.load(REFERENCE_FILE) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Path of a tiny read-only dataset (32 scripted episodes of at most 20 steps, full annulus).

    Shared by the whole session: open it with ``disa_iql.data.open_dataset`` (read-only) and
    never modify it; copy it first (``shutil.copytree``) to corrupt or rewrite it.
    """
    return make_tiny_dataset(tmp_path_factory.mktemp("datasets") / "tiny")


@pytest.fixture(scope="session")
def tiny_run(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory):
    """``tiny_run(algo, *overrides)``: the run directory of the tiny training run
    (``train_helpers.TINY_RUN``) of ``algo`` on ``tiny_dataset``, trained once per session
    (and xdist worker) for each ``(algo, overrides)``. Read it, never modify it: copy it
    first (``shutil.copytree``) to resume, damage or rerun it."""
    from train_helpers import compose_train

    from disa_iql.train.app import run

    runs: dict[tuple[str, ...], Path] = {}

    def get(algo: str, *overrides: str) -> Path:
        key = (algo, *overrides)
        if key not in runs:
            run_dir = tmp_path_factory.mktemp(f"tiny_run_{algo}")
            run(compose_train(tiny_dataset, *overrides, algo=algo), run_dir)
            runs[key] = run_dir
        return runs[key]

    return get
