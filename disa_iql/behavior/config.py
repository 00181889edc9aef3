"""Structured config of the behaviour-policy trainer (Hydra group ``behavior``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from hydra.core.config_store import ConfigStore

from disa_iql.errors import ConfigError


@dataclass
class BERConfig:
    """Back-stepping experience replay.

    ``share_start``: share of each batch drawn from the back-stepping buffer at the start,
    decaying linearly to 0 over ``decay_env_steps``; ``k_filter``: reversal-error threshold K.
    """

    enabled: bool = True
    share_start: float = 0.5
    decay_env_steps: int = 400_000
    k_filter: float = 0.5
    min_start_distance: float = 0.1


@dataclass
class BehaviorConfig:
    """Online SAC (+ BER) on the batched SoftSnakeEnv, goal region ``full``, paper mode.

    The defaults trained the shipped checkpoint (98.8 % success on 500 goals after 160 000
    env steps, 75 000 gradient steps; about 65 min on one loaded CPU core).
    """

    name: str = "sac_ber"
    n_envs: int = 32
    total_env_steps: int = 160_000
    time_budget_min: float = 110.0  # training wall time, summed over a resumed run's sessions
    warmup_env_steps: int = 10_000
    updates_per_iteration: int = 16
    batch_size: int = 256
    buffer_size: int = 1_000_000
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    scale_lb: float = 0.1
    alpha_init: float = 0.2
    eval_every_env_steps: int = 20_000
    eval_goals: int = 500
    stop_at_success: float = 1.01
    #: success band [low, high] of a medium checkpoint: at the first evaluation inside it, the
    #: actor goes to ``run_dir/medium/`` and the replay buffer's real transitions to
    #: ``run_dir/medium/replay/`` (D4RL's medium and medium-replay sources); None: no snapshot
    medium_band: list[float] | None = None
    stop_at_medium: bool = False  # end the training once the medium snapshot is saved
    ber: BERConfig = field(default_factory=BERConfig)

    def __post_init__(self) -> None:
        if self.medium_band is not None:
            low, high = self.medium_band
            if not 0 <= low <= high <= 1:
                raise ConfigError(
                    f"behavior.medium_band={self.medium_band}: need 0 <= low <= high <= 1"
                )
            if self.buffer_size < self.total_env_steps:
                raise ConfigError(
                    f"behavior.medium_band needs the whole replay kept: buffer_size "
                    f"({self.buffer_size}) >= total_env_steps ({self.total_env_steps})"
                )


@dataclass
class BehaviorLoggerConfig:
    """wandb mode: ``offline`` (default, no account), ``online`` or ``disabled``; CSV always."""

    wandb: str = "offline"
    project: str = "disa-iql-behavior"


@dataclass
class BehaviorAppConfig:
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    logger: BehaviorLoggerConfig = field(default_factory=BehaviorLoggerConfig)
    seed: int = 0
    threads: int = 1
    export_dir: str | None = None  # copy the best checkpoint here at the end; None: keep it
    #: continue from ``<run dir>/state/`` (saved at every evaluation) when its config is this
    #: one but for ``behavior.total_env_steps``, ``time_budget_min``, ``stop_at_success`` and
    #: ``stop_at_medium`` (disa_iql.behavior.state.RESUME_KEYS); false: remove it, start over
    resume: bool = True


def register_behavior_configs() -> None:
    """Register the schemas so the YAMLs in conf/ are type-checked at composition."""
    cs = ConfigStore.instance()
    cs.store(name="train_behavior_schema", node=BehaviorAppConfig)
    cs.store(group="behavior", name="behavior_schema", node=BehaviorConfig)
