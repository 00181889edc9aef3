"""Helpers of the CLI tests: ``python -m MODULE ARGS`` run in this process or in a new one.

A new Python process pays 10 to 16 s (on a loaded 2-core machine) importing torch, torchrl and
the apps before it does anything; the pytest worker has imported them already.
:func:`run_module` runs the very command in this process instead: ``runpy`` executes the
module's ``__main__`` code as ``python -m`` does (``sys.argv`` from ``args``,
``__name__ == "__main__"``), its ``SystemExit`` is the exit status, an uncaught exception is
printed with its traceback and is status 1, and warnings are printed to stderr, as the
interpreter does. What an app changes in the process is put back afterwards (logging, which
Hydra configures for every job; Hydra's singletons; random generators; torch's thread count;
the working directory; environment variables), so later tests of the worker see none of it.

:func:`run_module_subprocess` runs the same command in a new process; the tests keep it where a
separate process is the point (signals, a fresh interpreter reading files) and as the slow
twin of an in-process test. :func:`plugin_loaded` imports a plugin package as the apps do and
removes everything it registered afterwards.
"""

from __future__ import annotations

import copy
import logging
import os
import random
import runpy
import subprocess
import sys
import traceback
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
#: environment variables to set for a command (``None``: unset)
Env = Mapping[str, str | None]


@dataclass
class CliRun:
    """What a command did: exit status and its output."""

    code: int
    out: str
    err: str

    @property
    def output(self) -> str:
        """stdout, then stderr."""
        return self.out + self.err


def _exit_status(code: Any) -> int:
    """The exit status of ``SystemExit(code)``, as the interpreter computes it (a message is
    printed to stderr and is status 1)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def _logging_state() -> dict[str, tuple]:
    loggers = dict(logging.Logger.manager.loggerDict)
    loggers[""] = logging.getLogger()
    return {
        name: (lg.level, list(lg.handlers), lg.propagate, lg.disabled)
        for name, lg in loggers.items()
        if isinstance(lg, logging.Logger)
    }


def _restore_logging(saved: dict[str, tuple]) -> None:
    """Put back every logger's level, handlers and flags (Hydra's ``dictConfig`` of each job
    replaces the root logger's handlers with a console and a job-log file handler); the
    handlers added meanwhile are closed (the job log files)."""
    kept = {id(h) for state in saved.values() for h in state[1]}
    loggers = dict(logging.Logger.manager.loggerDict)
    loggers[""] = logging.getLogger()
    for name, lg in loggers.items():
        if not isinstance(lg, logging.Logger):
            continue
        for handler in lg.handlers:
            if id(handler) not in kept:
                handler.close()
        level, handlers, propagate, disabled = saved.get(name, (logging.NOTSET, [], True, False))
        lg.setLevel(level)
        lg.handlers[:] = handlers
        lg.propagate, lg.disabled = propagate, disabled


@contextmanager
def process_state_restored(cwd: Path | None = None, env: Env | None = None) -> Iterator[None]:
    """Run the block in ``cwd`` with ``env`` set (``None``: unset), then put back what a CLI
    changes in the process: environment, working directory, ``sys.argv``, logging, Hydra's
    singletons (GlobalHydra cleared), the global random generators, torch's thread count."""
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.core.singleton import Singleton
    from omegaconf.basecontainer import BaseContainer

    environ, old_cwd, argv = dict(os.environ), os.getcwd(), list(sys.argv)
    logs, threads = _logging_state(), torch.get_num_threads()
    hydra_cfg = HydraConfig.instance().cfg
    instances, singletons = Singleton._instances, dict(Singleton._instances)
    resolvers = dict(BaseContainer._resolvers)
    py_state, np_state = random.getstate(), np.random.get_state()
    try:
        with torch.random.fork_rng(devices=[]):
            for key, value in (env or {}).items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
            if cwd is not None:
                os.chdir(cwd)
            yield
    finally:
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(environ)
        sys.argv[:] = argv
        _restore_logging(logs)
        torch.set_num_threads(threads)
        # joblib's launcher replaces the singletons by copies in each job (set_state)
        Singleton._instances = instances
        instances.clear()
        instances.update(singletons)
        BaseContainer._resolvers.clear()
        BaseContainer._resolvers.update(resolvers)
        HydraConfig.instance().cfg = hydra_cfg
        GlobalHydra.instance().clear()
        random.setstate(py_state)
        np.random.set_state(np_state)


def _show_on_stderr(message, category, filename, lineno, file=None, line=None) -> None:
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


@contextmanager
def interpreter_warnings() -> Iterator[None]:
    """Warnings as a new interpreter shows them: its default filters, printed to stderr (not
    collected by pytest), so that a check of a command's stderr sees them as in a subprocess;
    runpy's note that the module was imported before (by this test process) is left out."""
    with warnings.catch_warnings():
        warnings.resetwarnings()
        warnings.simplefilter("default")
        for category in (
            ResourceWarning,
            ImportWarning,
            PendingDeprecationWarning,
            DeprecationWarning,
        ):
            warnings.filterwarnings("ignore", category=category)
        warnings.filterwarnings("default", category=DeprecationWarning, module="__main__")
        warnings.filterwarnings("ignore", r".*found in sys\.modules", RuntimeWarning)
        warnings.showwarning = _show_on_stderr
        yield


def run_module(
    module: str,
    args: list[str],
    capture: pytest.CaptureFixture,
    *,
    cwd: Path | None = None,
    env: Env | None = None,
) -> CliRun:
    """``python -m MODULE ARGS`` in this process (see the module docstring); ``capture``:
    the test's ``capsys`` or ``capfd``, whose output so far is discarded."""
    capture.readouterr()
    with process_state_restored(cwd, env):
        sys.argv[:] = [module, *args]  # runpy sets argv[0] to the module's file
        try:
            with interpreter_warnings():
                runpy.run_module(module, run_name="__main__", alter_sys=True)
            code = 0
        except SystemExit as stop:
            code = _exit_status(stop.code)
        except Exception:  # an uncaught exception: its traceback, status 1
            traceback.print_exc()
            code = 1
        sys.stdout.flush()
        sys.stderr.flush()
    out, err = capture.readouterr()
    return CliRun(code, out, err)


def run_module_subprocess(
    module: str,
    args: list[str],
    *,
    cwd: Path | None = None,
    env: Env | None = None,
    timeout: float = 600,
) -> CliRun:
    """``python -m MODULE ARGS`` in a new process (``env`` on top of this one's)."""
    environ = {**os.environ, **(env or {})}
    environ = {k: v for k, v in environ.items() if v is not None}
    proc = subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=cwd or REPO,
        env=environ,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    return CliRun(proc.returncode, proc.stdout, proc.stderr)


def run_cli(
    in_process: bool, module: str, args: list[str], capture: pytest.CaptureFixture, **kwargs: Any
) -> CliRun:
    """:func:`run_module` (``in_process``) or :func:`run_module_subprocess` of the command."""
    if in_process:
        return run_module(module, args, capture, **kwargs)
    return run_module_subprocess(module, args, **kwargs)


#: the runners of a test parametrised over both: in this process (fast) and in a new one (slow)
IN_PROCESS = pytest.param(True, id="in_process")
SUBPROCESS = pytest.param(False, id="subprocess", marks=pytest.mark.slow)


# ---------------------------------------------------------------- plugins


def registry_state() -> dict[str, Any]:
    """Copies of everything a plugin registers into: the algorithm, penalty and study registries,
    Hydra's ConfigStore (algorithms, penalties and tasks), the imported modules."""
    from hydra.core.config_store import ConfigStore

    from disa_iql.algorithms import ALGORITHMS
    from disa_iql.penalties import PENALTY_REGISTRY
    from disa_iql.study import STUDIES

    return {
        "algorithms": dict(ALGORITHMS),
        "penalties": dict(PENALTY_REGISTRY),
        "studies": dict(STUDIES),
        "config_store": copy.deepcopy(ConfigStore.instance().repo),
        "modules": set(sys.modules),
    }


def _restore_registries(saved: dict[str, Any], where: Path) -> None:
    from hydra.core.config_store import ConfigStore

    from disa_iql.algorithms import ALGORITHMS
    from disa_iql.penalties import PENALTY_REGISTRY
    from disa_iql.study import STUDIES

    for registry, entries in (
        (ALGORITHMS, saved["algorithms"]),
        (PENALTY_REGISTRY, saved["penalties"]),
        (STUDIES, saved["studies"]),
    ):
        registry.clear()
        registry.update(entries)
    ConfigStore.instance().repo = copy.deepcopy(saved["config_store"])
    for name in set(sys.modules) - saved["modules"]:
        file = getattr(sys.modules[name], "__file__", None)
        if file and Path(file).resolve().is_relative_to(where.resolve()):
            del sys.modules[name]


@contextmanager
def plugin_loaded(where: Path, modules: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Load the plugin ``modules`` (``DISA_IQL_PLUGINS``) from the directory ``where`` as the
    apps do when imported (:func:`disa_iql.plugins.load_plugins`), with the variable set and
    ``where`` on ``sys.path`` (also for subprocesses: ``PYTHONPATH``); afterwards the registries
    are as before and the plugin's modules are no longer imported.

    The training app and the built-in studies are imported first: what they register
    themselves (schemas, built-in algorithms, penalties and studies) must not be taken back
    with the plugin's registrations."""
    import disa_iql.train.app  # noqa: F401  (its own registrations come before the snapshot)
    from disa_iql.plugins import ENV_VAR, load_plugins
    from disa_iql.study.registry import load_builtin

    load_builtin()

    saved = registry_state()
    monkeypatch.syspath_prepend(str(where))
    monkeypatch.setenv(ENV_VAR, modules)
    path = os.pathsep.join([str(where), str(REPO), os.environ.get("PYTHONPATH", "")])
    monkeypatch.setenv("PYTHONPATH", path)
    try:
        load_plugins()
        yield
    finally:
        _restore_registries(saved, where)
