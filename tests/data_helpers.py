"""Helpers of the dataset tests: a tiny generated dataset and corrupted copies of it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

TINY_DATASET = {"n_episodes": 32, "max_steps": 20, "num_envs": 8, "seed": 0}


def make_tiny_dataset(
    path: Path,
    goal_region: str = "full",
    radius_range: tuple[float, float] = (0.3, 0.8),
    **overrides,
) -> Path:
    """Write a small scripted-controller dataset at ``path`` (about a second)."""
    from disa_iql.data import generate_dataset, scripted_source

    settings = {**TINY_DATASET, **overrides}
    source = scripted_source()
    env_kwargs = {
        **source.env_kwargs,
        "goal_region": goal_region,
        "radius_range": radius_range,
        "max_steps": settings.pop("max_steps"),
    }
    generate_dataset(
        path,
        source.make_policy,
        settings.pop("n_episodes"),
        env_kwargs,
        source.description,
        progress=False,
        **settings,
    )
    return path


def writable_copy(src: Path, dst: Path) -> Path:
    """Copy a dataset with fresh (writable) file modes, to corrupt it."""
    shutil.copytree(src, dst, copy_function=shutil.copyfile)
    return dst


def edit_metadata(path: Path, edit) -> None:
    """Apply ``edit(dict)`` to ``path/metadata.json`` in place."""
    file = path / "metadata.json"
    meta = json.loads(file.read_text())
    edit(meta)
    file.write_text(json.dumps(meta))
