"""User extensions: modules that register algorithms, penalties or tasks when imported.

The apps (training, reproduction) import them before Hydra composes a config, so what they
register is selectable on the command line (``algo=my_algo penalty=my_penalty task=my_task``)
without an edit to this package. Two ways to name them (``docs/extending.md``):

* the environment variable ``DISA_IQL_PLUGINS``: comma-separated module names importable
  from ``sys.path`` (e.g. ``PYTHONPATH=. DISA_IQL_PLUGINS=my_zoo.algos``); it is inherited by
  every job of a multirun and by the reproduction's training jobs;
* an installed package's entry points in the group ``disa_iql.plugins``
  (``[project.entry-points."disa_iql.plugins"] my_zoo = "my_zoo.algos"``).

Both import arbitrary code with the user's rights: whoever can set the environment variable,
or install a package into the environment, runs code in every app (``docs/extending.md``).
"""

from __future__ import annotations

import importlib
import os
from importlib.metadata import entry_points

from disa_iql.errors import ConfigError, reported_errors

ENV_VAR = "DISA_IQL_PLUGINS"
ENTRY_POINT_GROUP = "disa_iql.plugins"


def plugin_modules() -> list[str]:
    """The module names of :data:`ENV_VAR`, then of the ``disa_iql.plugins`` entry points."""
    named = [m.strip() for m in os.environ.get(ENV_VAR, "").split(",") if m.strip()]
    return named + [ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)]


def import_plugins() -> list[str]:
    """Import every plugin module (once; Python caches imports); returns their names. A
    module that cannot be imported is a ConfigError naming it and where it was named."""
    names = plugin_modules()
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as error:
            raise ConfigError(
                f"plugin module {name!r} (from {ENV_VAR} or the {ENTRY_POINT_GROUP!r} entry "
                f"points) cannot be imported: {error}; put its directory on PYTHONPATH or fix "
                "the name"
            ) from error
    return names


def load_plugins() -> list[str]:
    """:func:`import_plugins` as the apps call it, while their modules are imported (before
    any error reporter of theirs runs): a module that cannot be imported is reported as
    every expected error is (one line ``error: ...``, exit status 2;
    ``HYDRA_FULL_ERROR=1`` re-raises the ConfigError with its traceback)."""
    with reported_errors():
        return import_plugins()
