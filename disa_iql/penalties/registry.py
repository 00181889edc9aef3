"""One registry mapping a penalty name to its :class:`Penalty` class (and Hydra schema)."""

from __future__ import annotations

from typing import Any, TypeVar

from hydra.core.config_store import ConfigStore

from disa_iql.errors import ConfigError
from disa_iql.penalties.base import Penalty

P = TypeVar("P", bound=type[Penalty])

PENALTY_REGISTRY: dict[str, type[Penalty]] = {}
#: where a penalised algorithm holds its penalty in the train config (``penalty=<name>``
#: on the command line selects ``algo.penalty``)
PENALTY_PACKAGE = "algo.penalty"


def register_penalty(cls: P) -> P:
    """Class decorator: make a :class:`Penalty` subclass selectable as ``penalty=<name>``,
    ``name`` being its ``Config``'s default name; also stores ``Config`` as the Hydra config
    ``penalty/<name>`` (package ``algo.penalty``)."""
    if not (isinstance(cls, type) and issubclass(cls, Penalty)) or cls.Config is None:
        raise TypeError(f"{cls!r} is not a Penalty subclass with a Config dataclass")
    name = cls.Config.name
    if name in ("", "???"):
        raise ValueError(f"{cls.__name__}.Config must give `name` a default (the penalty's name)")
    if name in PENALTY_REGISTRY and PENALTY_REGISTRY[name] is not cls:
        raise ValueError(f"penalty {name!r} is already registered")
    PENALTY_REGISTRY[name] = cls
    ConfigStore.instance().store(
        group="penalty", name=name, node=cls.Config, package=PENALTY_PACKAGE
    )
    return cls


def available_penalties() -> list[str]:
    """Sorted names of every registered penalty."""
    return sorted(PENALTY_REGISTRY)


def penalty_class(name: str) -> type[Penalty]:
    """The penalty registered under ``name``; an unknown name is a ConfigError listing the
    registered ones."""
    try:
        return PENALTY_REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown penalty {name!r}; valid penalties: {', '.join(available_penalties())} "
            "(register your own with disa_iql.penalties.register_penalty)"
        ) from None


def make_penalty(name: str, **kwargs: Any) -> Penalty:
    """Build the penalty registered under ``name`` with hyperparameters ``kwargs`` (the
    others keep their ``Config`` defaults); an unknown name is a ConfigError listing the
    registered ones (:func:`penalty_class`)."""
    return penalty_class(name)(**kwargs)
