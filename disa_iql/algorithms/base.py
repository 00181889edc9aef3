"""The algorithm record, the registry and what every algorithm shares.

An algorithm is one module of this package (or of a user's package, ``docs/extending.md``):
a config dataclass (a subclass of :class:`AlgoConfig`: the hyperparameters and their
defaults, written once, and the Hydra schema of ``algo=<name>``), a builder
``(config, obs_dim, act_dim) -> Algorithm``, a display label and colour, registered as one
:class:`AlgorithmSpec` with :func:`register_algorithm`. The batch keys an algorithm needs
are its loss's ``in_keys`` (TorchRL's convention); the training app keeps only those.

A builder receives an instance of its config dataclass (``cfg.expectile``; Enum fields as
Enums, the penalty as its own config dataclass): :func:`make_algorithm` turns whatever it is
given (the composed ``algo`` node, or a plain dict as a run's ``config.json`` records it)
into that instance once, with :func:`algo_config`, refusing unknown keys and wrong types as
composition does.

An algorithm whose config has a ``penalty`` field is *penalised*: ``penalty=<name>`` on the
command line selects that field (``algo.penalty``), and its run directories are named
``<algo>_<penalty>`` (:func:`run_tag`).

One Adam (``fused=True``: one kernel per step, CPU included) holds a parameter group per
network with that network's learning rate: the losses of each network only reach that
network, so this equals one optimiser per network.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar, Protocol, TypeVar

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule

from disa_iql.errors import ConfigError
from disa_iql.penalties.registry import PENALTY_PACKAGE, available_penalties, penalty_class
from disa_iql.precision import bf16_gemms, emulates_bf16
from disa_iql.validation import (
    AT_LEAST_ONE,
    HALF_OPEN_UNIT,
    POSITIVE,
    Bound,
    reported_as_config_error,
)


class PolicyHead(Enum):
    """The actor heads of :mod:`disa_iql.networks` (a typo fails at composition)."""

    tanh_normal = "tanh_normal"
    gaussian_tanh_mean = "gaussian_tanh_mean"
    deterministic = "deterministic"


@dataclass
class AlgoConfig:
    """Fields shared by every algorithm. Learning rates are Adam's, per network."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "hidden_sizes": AT_LEAST_ONE,
        "lr_actor": POSITIVE,
        "total_steps": AT_LEAST_ONE,
    }

    name: str = "???"
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    # tanh_normal | gaussian_tanh_mean | deterministic (disa_iql.networks; docs/baselines.md)
    policy_head: PolicyHead = PolicyHead.gaussian_tanh_mean
    lr_actor: float = 1e-4
    total_steps: int = 60_000  # gradient steps of the run (set from experiment.steps)


@dataclass
class CriticConfig(AlgoConfig):
    """Fields of the actor-critic algorithms."""

    BOUNDS: ClassVar[dict[str, Bound]] = {
        "lr_qvalue": POSITIVE,
        "gamma": HALF_OPEN_UNIT,
        "tau": HALF_OPEN_UNIT,
        "num_qvalue_nets": AT_LEAST_ONE,
    }

    lr_qvalue: float = 1e-4
    gamma: float = 0.99
    tau: float = 0.005  # Polyak rate of the target Q networks
    num_qvalue_nets: int = 2
    loss_function: str = "l2"


class Schedule(Protocol):
    """Something stepped once per gradient step (``SoftUpdate``, DiSA-IQL's alpha_t)."""

    def step(self) -> None: ...


@dataclass
class Algorithm:
    """Everything a training loop needs for one offline algorithm.

    ``actor`` maps ``observation`` to ``action`` in [-1, 1]^A (the evaluation policy runs it
    in deterministic mode, :mod:`disa_iql.policy`); ``schedules`` are stepped after every
    optimiser step, in order. With ``matmul_dtype=torch.bfloat16`` the loss runs under bf16
    autocast: the network matmuls in bf16, their outputs, the targets and the losses in
    float32 (:mod:`disa_iql.networks`), parameters, gradients and optimiser state float32.
    """

    name: str
    loss: LossModule
    optimizer: torch.optim.Optimizer
    actor: TensorDictModuleBase
    schedules: tuple[Schedule, ...] = ()
    #: ``loss_*`` terms that are logged but not optimised (e.g. CQL's BC warm-start term)
    logged_only: frozenset[str] = frozenset()
    matmul_dtype: torch.dtype | None = None  # None: float32 throughout
    #: empty: one step on the sum of the terms; else one step per term in this order, each
    #: term from a fresh pass on the networks the previous steps updated (the authors' IQL
    #: family: Q, then V, then the actor)
    sequential_terms: tuple[str, ...] = ()
    #: the loss draws no random numbers (a batch fixes its value), so several seeds can be
    #: trained as one vmapped ensemble (:mod:`disa_iql.algorithms.stacked`); CQL samples
    stackable: bool = False
    #: run bf16 GEMMs on the fp32 kernels (:mod:`disa_iql.precision`, the same arithmetic);
    #: None: where the CPU has no bf16 instructions and the native GEMM is a slow fallback
    emulate_bf16: bool | None = None

    @property
    def bf16_settings(self) -> list[str]:
        """The config keys that give its update bf16 matmuls: ``experiment.precision``
        (``matmul_dtype``) and CQL's ``algo.precision``; empty in fp32."""
        return [
            key
            for key, on in (
                ("experiment.precision", self.matmul_dtype == torch.bfloat16),
                ("algo.precision", getattr(self.loss, "precision", "") == "bf16"),
            )
            if on
        ]

    @property
    def asks_bf16(self) -> bool:
        """Whether its update has bf16 matmuls (:attr:`bf16_settings`)."""
        return bool(self.bf16_settings)

    @functools.cached_property
    def emulating_bf16(self) -> bool:
        """Whether :meth:`update` runs under :class:`~disa_iql.precision.EmulatedBF16Gemms`:
        it :attr:`asks_bf16` and ``emulate_bf16`` (None: where
        :func:`~disa_iql.precision.emulates_bf16` of its device)."""
        if not self.asks_bf16 or self.emulate_bf16 is False:
            return False
        return self.emulate_bf16 or emulates_bf16(next(self.loss.parameters()).device)

    def state_finite(self) -> bool:
        """Whether every float tensor of the loss module's state (networks, target networks,
        ``log_alpha``...) is finite: one ``isfinite`` over them all, flattened (a check at log
        and checkpoint steps, not per step)."""
        floats = [
            t.detach().reshape(-1)
            for t in self.loss.state_dict().values()
            if isinstance(t, torch.Tensor) and t.is_floating_point()
        ]
        return bool(torch.cat(floats).isfinite().all()) if floats else True

    def _autocast(self) -> AbstractContextManager:
        """bf16 autocast on the loss's device with ``matmul_dtype``, else a no-op."""
        if self.matmul_dtype is None:
            return nullcontext()
        device = next(self.loss.parameters()).device.type
        return torch.autocast(device, dtype=self.matmul_dtype)

    def _forward(self, batch: TensorDictBase) -> TensorDictBase:
        with self._autocast():
            return self.loss(batch)

    def _step(self, loss: torch.Tensor) -> None:
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()  # parameters without a gradient are left as they are

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on the sum of the ``loss_*`` terms (or one per term of
        ``sequential_terms``), then every schedule's step; returns the loss terms detached
        (with ``sequential_terms``, each term as its own step saw it)."""
        with bf16_gemms(self.emulating_bf16):
            out = self._update(batch)
        for schedule in self.schedules:
            schedule.step()
        return out.detach()

    def _update(self, batch: TensorDictBase) -> TensorDictBase:
        if self.sequential_terms:
            terms = {}
            for key in self.sequential_terms:
                out = self._forward(batch)
                self._step(out[key])
                terms[key] = out[key]
            out.update(terms)
        else:
            out = self._forward(batch)
            self._step(
                sum(
                    value
                    for key, value in out.items()
                    if key.startswith("loss_") and key not in self.logged_only
                )
            )
        return out


#: ``(config, obs_dim, act_dim) -> Algorithm``, the config an instance of the algorithm's
#: config dataclass (:func:`algo_config`)
Builder = Callable[[AlgoConfig, int, int], Algorithm]
C = TypeVar("C", bound=AlgoConfig)


@dataclass(frozen=True)
class AlgorithmSpec:
    """One registered algorithm: its config dataclass (``name`` default = registry name),
    builder ``(config, obs_dim, act_dim) -> Algorithm`` (``config`` an instance of that
    dataclass), and how reports show it."""

    config: type[AlgoConfig]
    build: Builder
    label: str  # table column and legend name, e.g. "DiSA-IQL"
    color: str | None = None  # a matplotlib colour; None: the next of the default cycle

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def penalised(self) -> bool:
        """Whether the config holds a ``penalty`` (selected with ``penalty=<name>``)."""
        return any(f.name == "penalty" for f in dataclasses.fields(self.config))


#: registry name -> spec, in registration order (the built-ins in the paper's column order)
ALGORITHMS: dict[str, AlgorithmSpec] = {}


def register_algorithm(
    config: type[C],
    build: Callable[[C, int, int], Algorithm],
    label: str,
    color: str | None = None,
) -> AlgorithmSpec:
    """Register ``AlgorithmSpec(config, build, label, color)``: selectable as ``algo=<name>``
    (``name``: the config's default) and known to the reports; ``build`` receives an
    instance of ``config``.

    Stores the config dataclass as the Hydra config ``algo/<name>``; for a penalised
    algorithm its default penalty (the dataclass's) becomes the Hydra default of
    ``penalty`` when ``algo=<name>`` (``conf/train.yaml``: ``optional penalty: ${algo}``).
    """
    spec = AlgorithmSpec(config, build, label, color)
    name = spec.name
    if name in ("", "???"):
        raise ValueError(f"{spec.config.__name__} must give `name` a default (the registry name)")
    if name in ALGORITHMS and ALGORITHMS[name] != spec:
        raise ValueError(f"algorithm {name!r} is already registered")
    ALGORITHMS[name] = spec
    cs = ConfigStore.instance()
    node = OmegaConf.structured(spec.config)
    if spec.penalised:
        default_penalty = node.penalty.name
        node.penalty = MISSING  # filled by the penalty group (a typed merge needs it empty)
        cs.store(
            group="penalty",
            name=name,
            node={"defaults": [default_penalty]},
            package=PENALTY_PACKAGE,
        )
    cs.store(group="algo", name=name, node=node)
    return spec


def algorithm_spec(name: str) -> AlgorithmSpec:
    """The spec registered as ``name``; a ConfigError listing the registered ones."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ConfigError(
            f"unknown algorithm {name!r}; valid: {', '.join(sorted(ALGORITHMS))} (register "
            "your own with disa_iql.algorithms.register_algorithm)"
        ) from None


def algo_label(name: str) -> str:
    """How tables and legends name the algorithm registered as ``name``."""
    return algorithm_spec(name).label


def algo_config(cfg: AlgoConfig | Mapping[str, Any]) -> AlgoConfig:
    """The config dataclass instance of the algorithm named by ``cfg``'s ``name``: ``cfg`` (an
    ``algo`` node, resolved here, or a plain mapping as a run's ``config.json`` holds it)
    merged onto the dataclass's defaults, Enum fields as Enums; an instance is returned as
    it is. A penalised algorithm's ``penalty`` becomes the config dataclass of the penalty
    its ``name`` selects (unset fields at that penalty's defaults; no ``penalty``: the
    dataclass's default). An unknown key, a wrong type or an unset value is a one-line
    ConfigError naming the key (as composition refuses them)."""
    if isinstance(cfg, AlgoConfig):
        return cfg
    with reported_as_config_error("algo"):
        values = dict(
            OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
        )
    if "name" not in values:
        raise ConfigError(
            f"algo has no name; set algo.name (valid: {', '.join(sorted(ALGORITHMS))})"
        )
    spec = algorithm_spec(values["name"])
    node = OmegaConf.structured(spec.config)
    penalty = values.get("penalty")
    if spec.penalised and dataclasses.is_dataclass(penalty):
        penalty = OmegaConf.structured(penalty)
    if spec.penalised and penalty == MISSING:  # a merge would keep the default penalty
        raise ConfigError(
            f"algo.penalty is not set: algo={spec.name} holds a penalty; select one with "
            f"penalty=<name> (registered: {', '.join(available_penalties())})"
        )
    if spec.penalised and isinstance(penalty, Mapping):
        config = penalty_class(penalty.get("name", node.penalty.name)).Config
        with reported_as_config_error("algo.penalty"):
            values["penalty"] = OmegaConf.merge(OmegaConf.structured(config), penalty)
        node.penalty = MISSING  # typed by the selected penalty's dataclass (as composition)
    with reported_as_config_error("algo"):
        return OmegaConf.to_object(OmegaConf.merge(node, values))


def make_algorithm(cfg: AlgoConfig | Mapping[str, Any], obs_dim: int, act_dim: int) -> Algorithm:
    """Build the algorithm named by ``cfg``'s ``name`` with its builder, from its config dataclass
    instance (:func:`algo_config` of ``cfg``)."""
    config = algo_config(cfg)
    return algorithm_spec(config.name).build(config, obs_dim, act_dim)


def require_policy_head(cfg: AlgoConfig, head: PolicyHead, reason: str) -> None:
    """Refuse an actor head other than ``head``, the one the algorithm's loss needs: a
    ConfigError ``algo.policy_head=<its head>: <reason>; set algo.policy_head=<head>``."""
    if cfg.policy_head is not head:
        raise ConfigError(
            f"algo.policy_head={cfg.policy_head.name!r}: {reason}; set algo.policy_head={head.name}"
        )


def run_tag(algo: str, penalty: str | None = None) -> str:
    """A run's directory name before ``_seed<seed>``: ``<algo>``, or ``<algo>_<penalty>`` for
    a penalised algorithm (``penalty`` is ignored for the others)."""
    return f"{algo}_{penalty}" if algorithm_spec(algo).penalised else algo


def adam(
    loss: LossModule, cfg: AlgoConfig, *networks: str, **extra: tuple[list, float]
) -> torch.optim.Adam:
    """One fused Adam with a named parameter group per network: for each of ``networks``
    (``"actor"``, ``"qvalue"``, ``"value"``) the parameters of ``loss.<network>_network_params``
    at ``cfg.lr_<network>``, then the ``extra`` groups ``name=(tensors, lr)``."""
    groups = {
        name: (
            list(getattr(loss, f"{name}_network_params").values(True, True)),
            getattr(cfg, f"lr_{name}"),
        )
        for name in networks
    } | extra
    return torch.optim.Adam(
        [{"params": params, "lr": lr, "name": name} for name, (params, lr) in groups.items()],
        fused=True,
    )
