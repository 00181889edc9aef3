"""One writer per run directory: ``<run dir>/.lock``, an ``fcntl.flock`` held for the whole run.

The lock file holds its holder's pid, host and start time (JSON), which a refused second
writer names. The kernel drops the lock when its process dies, however it dies; a lock file
that is still there but no longer locked was left by a killed run, and the next run takes it
over with a message. A clean exit removes the file. On a file system without ``flock`` the run
goes on with a warning, refused only by a live holder on the same host. A ``.lock`` that is a
directory or a symbolic link (never followed) is refused with a ConfigError.

The holder of the lock is the one writer of the directory, so it removes the temporary files
that killed writers left (:func:`remove_stale_temporaries`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import socket
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from disa_iql.errors import ConfigError
from disa_iql.signals import process_alive

LOCK_FILE = ".lock"
#: a writer's temporary file (:func:`disa_iql.runinfo.temporary_path`): <name>.<pid>-<hex>.tmp
TEMPORARY = re.compile(r"(?P<name>.+)\.(?P<pid>\d+)-[0-9a-f]{8}\.tmp")


def _read(fd: int) -> dict[str, Any]:
    """The holder recorded in an open lock file (``{}`` when empty or unreadable)."""
    try:
        holder = json.loads(os.pread(fd, 4096, 0) or b"{}")
    except ValueError:
        return {}
    return holder if isinstance(holder, dict) else {}


def _describe(holder: dict[str, Any]) -> str:
    since = holder.get("started")
    at = f", since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since))}" if since else ""
    return f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')}{at}"


class RunLock:
    """Context manager holding ``<run_dir>/.lock``; a second writer gets a ConfigError."""

    def __init__(self, run_dir: str | Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_FILE
        self._fd: int | None = None

    def _refuse(self, holder: dict[str, Any]) -> ConfigError:
        return ConfigError(
            f"{self.run_dir} is in use by another training run ({_describe(holder)}; lock file "
            f"{self.path}): wait for it to finish or stop it (kill {holder.get('pid', '<pid>')}), "
            "or choose another hydra.run.dir"
        )

    def _open(self) -> int:
        """The lock file opened for writing (created if absent, never through a symbolic
        link); a ConfigError naming it when it is a directory or a link."""
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as error:
            if error.errno not in (errno.EISDIR, errno.ELOOP):
                raise
            what = "a directory" if error.errno == errno.EISDIR else "a symbolic link"
            raise ConfigError(
                f"{self.path} is {what}, not a lock file of a training run; remove it or "
                "choose another hydra.run.dir"
            ) from None

    def _open_locked(self) -> tuple[int, bool]:
        """An open, locked descriptor of the lock file, and whether ``flock`` works here."""
        while True:
            fd = self._open()
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read(fd)
                os.close(fd)
                raise self._refuse(holder) from None
            except OSError as error:  # ENOLCK, EOPNOTSUPP...: e.g. some network file systems
                print(
                    f"warning: cannot lock {self.path} ({error.strerror}); a second run on "
                    "this directory is detected only on this host",
                    file=sys.stderr,
                )
                return fd, False
            try:  # the holder we waited for may have removed the file on exit: lock the new one
                if os.path.samestat(os.fstat(fd), os.stat(self.path)):
                    return fd, True
            except FileNotFoundError:
                pass
            os.close(fd)

    def acquire(self) -> RunLock:
        """Take the lock (taking over a stale one) and record this process in it."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        fd, locked = self._open_locked()
        holder, host = _read(fd), socket.gethostname()
        pid = holder.get("pid")
        if holder and pid != os.getpid():
            same_host = holder.get("host") == host
            if not locked and same_host and isinstance(pid, int) and process_alive(pid):
                os.close(fd)
                raise self._refuse(holder)
            why = "no longer running" if same_host else "its lock is no longer held"
            if not locked and not same_host:
                why = "on another host: not checked"
            print(f"taking over the stale lock {self.path} of {_describe(holder)} ({why})")
        record = {"pid": os.getpid(), "host": host, "started": time.time()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(record).encode(), 0)
        os.fsync(fd)
        self._fd = fd
        return self

    def release(self) -> None:
        """Remove the lock file and drop the lock (a no-op when not held)."""
        if self._fd is None:
            return
        self.path.unlink(missing_ok=True)
        os.close(self._fd)  # closing drops the flock
        self._fd = None

    def remove_stale_temporaries(self, directory: Path, names: Iterable[str]) -> list[Path]:
        """Remove the temporaries of ``names`` (files this writer's kind writes) in
        ``directory`` that a dead writer left: its pid runs no more on this host (another
        writer on the directory is refused by the lock, so none is live). The removed paths."""
        if self._fd is None:
            raise RuntimeError("remove_stale_temporaries needs the lock held")
        names, removed = set(names), []
        for path in directory.glob("*.tmp") if directory.is_dir() else ():
            match = TEMPORARY.fullmatch(path.name)
            if not match or match["name"] not in names or not path.is_file():
                continue
            pid = int(match["pid"])
            if pid != os.getpid() and not process_alive(pid):
                path.unlink(missing_ok=True)
                removed.append(path)
        return removed

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()
