"""One way to build the simulator from a task's settings (and the action box of a mode)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from envs.soft_snake import SoftSnakeEnv, action_bounds

__all__ = ["ENV_SETTINGS", "action_bounds", "make_env"]

#: the SoftSnakeEnv settings a task config or a dataset's ``metadata["env"]`` may hold
ENV_SETTINGS = ("action_mode", "goal_region", "radius_range", "max_steps")


def make_env(settings: Mapping[str, Any], batch_size: int, **overrides: Any) -> SoftSnakeEnv:
    """A batch of ``batch_size`` envs with the :data:`ENV_SETTINGS` keys of ``settings`` (a
    task config, a dataset's ``metadata["env"]``; other keys such as a task's ``name`` are
    ignored), then ``overrides`` (``seed``, ``device``, ``dtype``, ``max_steps``, ...)."""
    kwargs = {k: settings[k] for k in ENV_SETTINGS if k in settings} | overrides
    if "radius_range" in kwargs:
        kwargs["radius_range"] = tuple(kwargs["radius_range"])
    return SoftSnakeEnv(batch_size, **kwargs)
