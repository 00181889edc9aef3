"""Value ranges of the structured configs, checked once per config node before any work.

A schema dataclass declares its ranges in a ``BOUNDS`` class variable (``{field: Bound}``,
inherited and extended along the class hierarchy); :func:`check_node` reads them from the
node's schema, so each range is written once, beside the field it constrains. Lists are
checked element-wise. :func:`check_finite` refuses NaN and infinities anywhere in a config.
:func:`reported_as_config_error` turns what composition refuses (an unknown key, a wrong type,
a missing value) into a one-line :class:`~disa_iql.errors.ConfigError` where code merges
values onto a schema itself.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException

from disa_iql.errors import ConfigError


@dataclass(frozen=True)
class Bound:
    """An interval of allowed values; ``None`` is unbounded on that side."""

    low: float | None = None
    high: float | None = None
    low_open: bool = True
    high_open: bool = False

    def holds(self, value: float) -> bool:
        """Whether ``value`` lies in the interval."""
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        if self.high is not None:
            return value < self.high if self.high_open else value <= self.high
        return True

    def __str__(self) -> str:
        if self.high is None:
            return f"{'>' if self.low_open else '>='} {self.low:g}"
        left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
        return f"in {left}{self.low:g}, {self.high:g}{right}"


POSITIVE = Bound(0.0)
AT_LEAST_ONE = Bound(1.0, low_open=False)
NON_NEGATIVE = Bound(0.0, low_open=False)
OPEN_UNIT = Bound(0.0, 1.0, high_open=True)  # (0, 1)
HALF_OPEN_UNIT = Bound(0.0, 1.0)  # (0, 1]


def bounds_of(schema: type) -> dict[str, Bound]:
    """Every ``BOUNDS`` entry along ``schema``'s class hierarchy (subclasses win)."""
    out: dict[str, Bound] = {}
    for cls in reversed(schema.__mro__):
        out |= getattr(cls, "BOUNDS", {})
    return out


def check_node(prefix: str, node: DictConfig) -> None:
    """Refuse a value of ``node`` or of a child node (e.g. ``algo.penalty``) outside its
    schema's :data:`BOUNDS` (``prefix``: the node's key in the config, for the message);
    ``None`` values are not checked."""
    for key in node:
        child = node._get_node(key)
        if isinstance(child, DictConfig) and not child._is_missing() and not child._is_none():
            check_node(f"{prefix}.{key}", child)
    schema = OmegaConf.get_type(node)
    for key, bound in bounds_of(schema).items() if isinstance(schema, type) else ():
        value = node.get(key)
        for item in value if isinstance(value, (list, ListConfig)) else [value]:
            if item is not None and not bound.holds(item):
                default = f" (default {getattr(schema, key)})" if hasattr(schema, key) else ""
                raise ConfigError(
                    f"{prefix}.{key}={value} is out of range: it must be {bound}{default}; "
                    "fix the override or the YAML"
                )


def _leaves(value: Any, key: str) -> Iterator[tuple[str, Any]]:
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _leaves(v, f"{key}.{k}" if key else str(k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _leaves(v, f"{key}[{i}]")
    else:
        yield key, value


def check_finite(config: dict[str, Any]) -> None:
    """Refuse NaN or infinite numbers anywhere in a resolved ``config`` container."""
    for key, value in _leaves(config, ""):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{key}={value} is not a finite number; set it to a finite value")


#: what to do about each kind of OmegaConf error (the first that the error is an instance of)
_FIXES = ((ConfigKeyError, "remove {key}"), (MissingMandatoryValue, "set {key}"))


@contextmanager
def reported_as_config_error(prefix: str) -> Iterator[None]:
    """Inside, an OmegaConf error of a structured config (an unknown key, a value of the wrong
    type or an invalid Enum name, a missing value: what composition refuses) becomes a one-line
    ConfigError ``<prefix>.<key>: <OmegaConf's reason>; <the fix>`` (``prefix``: the node's key
    in the config)."""
    try:
        yield
    except OmegaConfBaseException as error:
        key = ".".join(k for k in (prefix, str(getattr(error, "full_key", None) or "")) if k)
        reason = (str(getattr(error, "msg", None) or error).strip().splitlines() or [""])[0]
        fix = next((f for kind, f in _FIXES if isinstance(error, kind)), "fix {key}")
        raise ConfigError(f"{key}: {reason}; {fix.format(key=key)}") from None
