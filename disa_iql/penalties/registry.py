"""One registry mapping a config name to a :class:`Penalty` class."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from disa_iql.penalties.base import Penalty

P = TypeVar("P", bound=type[Penalty])

PENALTY_REGISTRY: dict[str, type[Penalty]] = {}


def register_penalty(name: str) -> Callable[[P], P]:
    """Class decorator: make a :class:`Penalty` subclass selectable as ``penalty.name=<name>``."""

    def decorator(cls: P) -> P:
        if not (isinstance(cls, type) and issubclass(cls, Penalty)):
            raise TypeError(f"{cls!r} is not a Penalty subclass")
        if name in PENALTY_REGISTRY and PENALTY_REGISTRY[name] is not cls:
            raise ValueError(f"penalty {name!r} is already registered")
        PENALTY_REGISTRY[name] = cls
        return cls

    return decorator


def available_penalties() -> list[str]:
    """Sorted names of every registered penalty."""
    return sorted(PENALTY_REGISTRY)


def make_penalty(name: str, **kwargs: Any) -> Penalty:
    """Build the penalty registered under ``name`` with its hyperparameters ``kwargs``."""
    try:
        cls = PENALTY_REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"unknown penalty {name!r}; valid penalties: {', '.join(available_penalties())}"
        ) from None
    return cls(**kwargs)
