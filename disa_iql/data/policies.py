"""Behaviour policies for dataset generation: a trained checkpoint or the scripted controller.

Each source gives a policy factory (``env -> policy``), the env keyword arguments the policy
was made for, and a JSON description for ``metadata.json``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from disa_iql.data.generate import Policy
from disa_iql.errors import ConfigError
from envs.controllers import ScriptedController
from envs.soft_snake import SoftSnakeEnv

if TYPE_CHECKING:
    from omegaconf import DictConfig

#: env keyword arguments a checkpoint may fix (the dataset config sets goal_region, max_steps)
CHECKPOINT_ENV_KEYS = ("action_mode", "radius_range")


@dataclass
class BehaviorSource:
    """A behaviour policy: ``make_policy(env)``, its ``env_kwargs`` and a ``description``."""

    make_policy: Callable[[SoftSnakeEnv], Policy]
    env_kwargs: dict
    description: dict


def scripted_source(action_mode: str = "paper", gain: float = 8.0) -> BehaviorSource:
    """``envs.controllers.ScriptedController`` (about 45% success on the full annulus)."""
    return BehaviorSource(
        make_policy=lambda env: ScriptedController(env, gain=gain),
        env_kwargs={"action_mode": action_mode},
        description={"kind": "scripted", "gain": gain, "path": None, "sha256": None},
    )


def checkpoint_source(path: str | Path, deterministic: bool = True) -> BehaviorSource:
    """The trained behaviour policy saved at ``path`` (``disa_iql.behavior.checkpoint``):
    its deterministic action (tanh of the mean), or with ``deterministic=False`` an action
    sampled from its TanhNormal head (torch's global generator)."""
    from disa_iql.behavior.checkpoint import checkpoint_sha256, load_behavior_policy

    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"no behaviour checkpoint at {path}: train one (python -m disa_iql.behavior, "
            "export_dir=checkpoints/behavior), point behavior.checkpoint=PATH at one, or "
            "generate with the scripted controller (behavior_source=scripted)"
        )
    policy, meta = load_behavior_policy(path, device="cpu", deterministic=deterministic)
    env = meta.get("env", {})
    unknown = sorted(set(env) - {*CHECKPOINT_ENV_KEYS, "goal_region", "max_steps"})
    if unknown:
        raise ValueError(
            f"{path}: checkpoint env settings {unknown} are not supported by dataset "
            f"generation (supported: {list(CHECKPOINT_ENV_KEYS)})"
        )
    return BehaviorSource(
        make_policy=lambda _env: policy,
        env_kwargs={k: env[k] for k in CHECKPOINT_ENV_KEYS if k in env},
        description={
            "kind": "checkpoint",
            "path": str(path),
            "sha256": checkpoint_sha256(path),
            "checkpoint_metadata": meta,
        },
    )


def behavior_from_config(cfg: DictConfig) -> BehaviorSource:
    """The ``behavior`` node (group ``behavior_source``) as a ``BehaviorSource``."""
    from hydra.utils import to_absolute_path

    if cfg.kind == "checkpoint":
        path = Path(to_absolute_path(cfg.checkpoint))
        if not path.exists():
            raise ConfigError(
                f"behavior.checkpoint={cfg.checkpoint}: no behaviour checkpoint at {path}; train "
                "one (python -m disa_iql.behavior, export_dir=checkpoints/behavior), point "
                "behavior.checkpoint=PATH at one, or use the scripted controller "
                "(behavior_source=scripted)"
            )
        return checkpoint_source(path)
    if cfg.kind == "scripted":
        return scripted_source(action_mode=cfg.action_mode, gain=cfg.gain)
    raise ConfigError(
        f"behavior.kind={cfg.kind!r}: must be 'checkpoint' or 'scripted' "
        "(behavior_source=checkpoint or behavior_source=scripted)"
    )
