"""The expected error of the simulator: bad input that the caller can fix."""

from __future__ import annotations


class EnvInputError(ValueError):
    """A bad env argument, goal or action; the message names the problem and the fix."""
