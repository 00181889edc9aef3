"""Expected errors and how every command line reports them.

An *expected* error is bad input or a damaged file that the user can fix: its message names the
problem and the fix. Every CLI catches :class:`UserError` (and the simulator's
``envs.EnvInputError``) and prints one line (``error: ...``)
and exits with status 2; the full traceback is shown with ``--debug`` (argparse CLIs) or
``HYDRA_FULL_ERROR=1`` (either). Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import errno
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from envs.errors import EnvInputError

T = TypeVar("T")

#: exit status of a command stopped by an expected error
EXIT_USER_ERROR = 2
#: the error numbers of a file system that cannot take a write: full, over quota, read-only
#: or forbidden
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})


class UserError(Exception):
    """Bad input or a damaged file; the message names the problem and the fix."""


class ConfigError(UserError, ValueError):
    """A config value that cannot work; the message names the key and the fix."""


class DatasetError(UserError, ValueError):
    """A dataset on disk is missing, incomplete or corrupted; the message names file and fix."""


class CheckpointError(UserError, ValueError):
    """A checkpoint that is missing, unreadable, corrupted or of another run; names the file."""


class OutputError(UserError, OSError):
    """An output that cannot be written (full disk, quota, read-only or forbidden place)."""


@contextmanager
def output_errors(what: str, fix: str) -> Iterator[None]:
    """Turn an ``OSError`` of :data:`DISK_ERRNOS` raised inside into an :class:`OutputError`
    ``cannot write <what>: <reason> (<file>); <fix>``; other errors pass unchanged."""
    try:
        yield
    except OSError as error:
        if error.errno not in DISK_ERRNOS:
            raise
        where = f" ({error.filename})" if error.filename else ""
        raise OutputError(f"cannot write {what}: {error.strerror}{where}; {fix}") from None


def debug_requested(argv: list[str] | None = None) -> bool:
    """Whether the user asked for full tracebacks: ``--debug`` in ``argv`` or
    ``HYDRA_FULL_ERROR=1`` in the environment."""
    return os.environ.get("HYDRA_FULL_ERROR") == "1" or "--debug" in (argv or [])


@contextmanager
def reported_errors(debug: bool = False) -> Iterator[None]:
    """Turn a :class:`UserError` raised inside into one line on stderr and exit status 2
    (re-raised unchanged when ``debug`` or :func:`debug_requested`)."""
    try:
        yield
    except (UserError, EnvInputError) as error:  # the simulator's bad inputs too
        if debug or debug_requested():
            raise
        print(f"error: {error}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_USER_ERROR) from None


def run_reporting_errors(fn: Callable[[], T], debug: bool = False) -> T:
    """``fn()`` inside :func:`reported_errors`."""
    with reported_errors(debug):
        return fn()
