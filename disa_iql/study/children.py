"""The reproduction's child processes (dataset generation, training multiruns): none outlives it.

A child runs in a process group of its own, which its multirun's joblib workers share. A SIGINT
(Ctrl-C) or SIGTERM to the reproduction is forwarded to that group (as SIGTERM) and the
reproduction waits for the whole group (each training run checkpoints first), then exits with
``128 + signal``.
On Linux the child gets SIGTERM from the kernel when the reproduction itself is killed
(``prctl(PR_SET_PDEATHSIG)``); what of a training multirun's group outlives the reproduction
(joblib workers, which that signal does not reach) is named by the next reproduction, from the
file :data:`GROUP_FILE` in the multirun's sweep dir, before it starts training there.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import FrameType

from disa_iql.errors import UserError
from disa_iql.signals import GracefulStop, process_alive

#: in a training multirun's sweep dir while it runs: its process group and command
GROUP_FILE = ".training_group.json"
PR_SET_PDEATHSIG = 1
PR_SET_CHILD_SUBREAPER = 36
LINUX = sys.platform.startswith("linux")


class SurvivorError(UserError, RuntimeError):
    """Processes of an earlier, killed reproduction still run where this one would train."""


def _prctl(option: int, value: int) -> None:
    """Linux ``prctl(option, value)`` (nothing elsewhere)."""
    if LINUX:
        ctypes.CDLL(None, use_errno=True).prctl(option, value, 0, 0, 0)


def _stop_with_parent(parent: int) -> None:
    """``preexec_fn`` of a child: SIGINT when its parent dies (also if it died already), as
    a Ctrl-C: a training run checkpoints and a joblib multirun's parent ends its workers."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # not ignored, as in a job started with &
    _prctl(PR_SET_PDEATHSIG, signal.SIGINT)
    if LINUX and os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGINT)


class ForwardedStop(GracefulStop):
    """:class:`GracefulStop` that also stops process :attr:`group` on SIGINT / SIGTERM."""

    def __init__(self) -> None:
        super().__init__()
        self.group: int | None = None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        super()._handle(signum, frame)
        self.forward()

    def forward(self) -> None:
        """Send SIGTERM to :attr:`group` if a signal was caught: a joblib multirun's parent
        would answer SIGINT by killing its workers before their runs checkpoint."""
        if self.signum and self.group is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.group, signal.SIGTERM)


def group_file(command: list[str]) -> Path | None:
    """:data:`GROUP_FILE` in the sweep dir of a training multirun ``command``
    (``hydra.sweep.dir=...``); ``None`` for other commands."""
    dirs = [a.split("=", 1)[1] for a in command if a.startswith("hydra.sweep.dir=")]
    return Path(dirs[-1]) / GROUP_FILE if dirs else None


def check_no_survivors(record: Path) -> None:
    """A :class:`SurvivorError` when the group recorded in ``record`` (by a reproduction that
    was killed) still runs; a record of a group that is gone is deleted."""
    try:
        found = json.loads(record.read_text())
        group = int(found["group"])
    except (OSError, ValueError, KeyError, TypeError):
        record.unlink(missing_ok=True)  # no record, or an unreadable one: nothing to find
        return
    if process_alive(group, group=True):
        raise SurvivorError(
            f"process group {group} of a killed reproduction still trains in {record.parent} "
            f"(recorded in {record}: {found.get('command', '?')}); stop it with "
            f"`kill -TERM -- -{group}` (its runs checkpoint and resume later) or wait for it, "
            "then rerun"
        )
    record.unlink()


def _reap(group: int) -> None:
    """Collect the exit status of every process of ``group`` that this process adopted
    (Linux subreaper) and that has ended, so that none is left a zombie."""
    with contextlib.suppress(ChildProcessError):
        while os.waitpid(-group, os.WNOHANG)[0]:
            pass


def _stop_group(group: int) -> None:
    """Once the child has exited: SIGTERM every second to what is left of its group
    until none is left. A joblib worker whose run stopped waits for more work of the dead
    multirun and ends on the repeat; a run still stopping takes the repeats as one request."""
    _reap(group)
    while process_alive(group, group=True):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(group, signal.SIGTERM)
        time.sleep(1.0)
        _reap(group)


def run_child(command: list[str]) -> int:
    """Run ``command`` in a process group of its own (output streamed); returns its exit
    status. A SIGINT / SIGTERM is forwarded to the group, which is waited for; then this
    process exits with ``128 + signal``. A training multirun's group is recorded in its
    sweep dir while it runs (:func:`check_no_survivors` first)."""
    record = group_file(command)
    if record is not None:
        check_no_survivors(record)
    _prctl(PR_SET_CHILD_SUBREAPER, 1)  # the group's orphans (joblib workers) are ours to wait
    with ForwardedStop() as stop:
        stop_with_us = functools.partial(_stop_with_parent, os.getpid())
        proc = subprocess.Popen(command, start_new_session=True, preexec_fn=stop_with_us)
        stop.group = proc.pid
        stop.forward()  # a signal caught while the child was starting
        if record is not None:
            record.parent.mkdir(parents=True, exist_ok=True)
            record.write_text(json.dumps({"group": proc.pid, "command": shlex.join(command)}))
        code = proc.wait()
        _stop_group(proc.pid) if stop.signum else _reap(proc.pid)
    if record is not None:
        record.unlink(missing_ok=True)
    stop.exit_if_requested(
        f"reproduction stopped, and its child (process group {proc.pid}) with it; finished "
        "runs are kept, rerun the same command to resume"
    )
    return code
