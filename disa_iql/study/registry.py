"""The registry of studies: the built-in specs (:mod:`disa_iql.study.specs`) and those of
plugin packages (``DISA_IQL_PLUGINS``, entry points; ``docs/studies.md``), each selectable as
``python -m disa_iql.reproduce study=<name>`` with no edit to the app."""

from __future__ import annotations

import importlib
import pkgutil

from hydra.core.config_store import ConfigStore

from disa_iql.errors import ConfigError
from disa_iql.study.base import Study

STUDIES: dict[str, Study] = {}


def register_study(cls: type[Study]) -> type[Study]:
    """Class decorator: register the study ``cls`` and store its options dataclass as the
    Hydra config ``study/<name>`` (its ``study`` field set to the name)."""
    if cls.name in STUDIES and type(STUDIES[cls.name]) is not cls:
        raise ValueError(f"study {cls.name!r} is already registered")
    STUDIES[cls.name] = cls()
    ConfigStore.instance().store(group="study", name=cls.name, node=cls.Options(study=cls.name))
    return cls


def study_spec(name: str) -> Study:
    """The study registered as ``name``; a ConfigError listing the registered ones."""
    load_builtin()
    if name not in STUDIES:
        raise ConfigError(f"no study {name!r}; registered: {', '.join(sorted(STUDIES))}")
    return STUDIES[name]


def load_builtin() -> None:
    """Import every module of :mod:`disa_iql.study.specs` (each registers its study)."""
    from disa_iql.study import specs

    for module in pkgutil.iter_modules(specs.__path__):
        importlib.import_module(f"{specs.__name__}.{module.name}")
