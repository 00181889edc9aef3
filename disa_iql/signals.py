"""Turn SIGTERM / SIGINT (Ctrl-C) into a stop request that long loops check between steps."""

from __future__ import annotations

import os
import signal
import sys
from types import FrameType
from typing import Any


class GracefulStop:
    """Context manager turning SIGTERM / SIGINT (Ctrl-C) into a request to stop.

    The loop finishes its current step, writes a checkpoint and exits with ``128 + signal``.
    SIGKILL cannot be caught: a killed run resumes from its last periodic checkpoint.
    """

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signum = signum

    def __enter__(self) -> GracefulStop:
        try:
            self._previous = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        except ValueError:  # not the main thread: keep the default handlers
            self._previous = {}
        return self

    def exit_if_requested(self, message: str) -> None:
        """If a signal was caught: print ``signal N: <message>`` to stderr and raise
        ``SystemExit(128 + N)`` (a loop calls this between its steps)."""
        if self.signum:
            print(f"signal {self.signum}: {message}", file=sys.stderr)
            raise SystemExit(128 + self.signum)

    def __exit__(self, *exc: object) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)


def process_alive(pid: int, group: bool = False) -> bool:
    """Whether process ``pid`` (``group``: any process of process group ``pid``) runs on this
    host; another user's process counts as running."""
    try:
        (os.killpg if group else os.kill)(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
