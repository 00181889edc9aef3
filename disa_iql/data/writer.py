"""Atomic, streamed dataset writes: chunks -> temporary sibling dir -> rename into place.

Nothing appears at the final path until every array is written, checksummed and
``metadata.json`` (with ``"complete": true``) exists. The temporary directory
``.<name>.partial-*`` holds a ``lock`` file that its writer keeps locked (``flock``) while it
runs; an exception or Ctrl-C removes the directory, and a killed process leaves it behind,
without ``metadata.json``, so it never opens.

The free space is checked before each memmapped file is created and the file is preallocated
(``os.posix_fallocate``) before anything is written through its mapping: on a full disk such a
write would kill the process with SIGBUS, while the check and the allocation raise an
``OSError``, which the writer reports as an ``OutputError`` (its temporary directory
deleted, nothing published).

Replacing a dataset (``overwrite=True``; only ever a directory that is one of our datasets)
takes two renames: the old dataset to ``<partial>/replaced``, then the new one to the path. If
the process dies between them, ``recover`` (run by the next writer, and by ``open_dataset``
when the path is missing) moves ``replaced`` back to the path; the next writer also deletes
the leftovers whose writer is gone.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import shutil
import stat
import tempfile
import time
import warnings
from pathlib import Path
from types import TracebackType

from tensordict import TensorDict, TensorDictBase

from disa_iql.data.layout import (
    FORMAT,
    FORMAT_VERSION,
    KEYS,
    METADATA_FILE,
    DatasetExistsError,
    check_dataset_name,
    dtype_name,
    key_name,
)
from disa_iql.data.validate import not_a_dataset, sha256_file
from disa_iql.errors import output_errors

__all__ = ["DatasetWriter", "partial_dirs", "recover", "sha256_file"]

PARTIAL = ".partial-"
LOCK_FILE = "lock"
REPLACED = "replaced"
DISCARDED = "discarded"
#: a leftover without a lock file (written before writers locked) is deleted after this age
UNLOCKED_STALE_S = 24 * 3600.0


def nbytes(data: TensorDictBase) -> int:
    """The bytes of every array of ``data`` (an expanded view counts in full)."""
    return sum(t.numel() * t.element_size() for t in data.values(True, True))


def require_space(directory: Path, needed: int) -> None:
    """An ENOSPC ``OSError`` when the file system of ``directory`` has less than ``needed``
    bytes free (torch's mapping of a new file would fail or die on it, see :func:`preallocate`)."""
    st = os.statvfs(directory)
    free = st.f_bavail * st.f_frsize
    if needed > free:
        message = f"No space left on device ({needed} bytes to write, {free} free)"
        raise OSError(errno.ENOSPC, message, str(directory))


def preallocate(root: Path) -> None:
    """Allocate the disk space of every memmapped file under ``root`` (an ``OSError`` such as
    ENOSPC when it is not there), so that writes through their mappings cannot fail."""
    for file in root.rglob("*.memmap"):
        fd = os.open(file, os.O_RDWR)
        try:
            if size := os.fstat(fd).st_size:
                os.posix_fallocate(fd, 0, size)
        except OSError as error:
            raise OSError(error.errno, error.strerror, str(file)) from None
        finally:
            os.close(fd)


def partial_dirs(path: Path) -> list[Path]:
    """The temporary directories of writes to ``path`` (``.<name>.partial-XXXXXXXX``)."""
    prefix = f".{path.name}{PARTIAL}"
    try:
        siblings = list(path.parent.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(
        p
        for p in siblings
        if p.name.startswith(prefix)
        and "." not in p.name[len(prefix) :]
        and p.is_dir()
        and not p.is_symlink()
    )


def recover(path: Path, clean: bool = False) -> bool:
    """Finish what killed writes to ``path`` left: move back a dataset that an interrupted
    overwrite left in ``<partial>/replaced`` (if the path is missing); with ``clean``, delete
    the leftovers whose writer is gone. Returns whether a dataset was restored."""
    restored = False
    for partial in partial_dirs(path):
        state, fd = _claim(partial)
        try:
            if state != "live" and _restore(partial, path):
                restored = True
                warnings.warn(
                    f"{path}: restored the dataset that an interrupted overwrite had moved to "
                    f"{partial / REPLACED}",
                    stacklevel=2,
                )
            stale = state == "gone" or (state == "unlocked" and _age(partial) > UNLOCKED_STALE_S)
            if clean and stale:
                shutil.rmtree(partial, ignore_errors=True)
        finally:
            if fd is not None:
                os.close(fd)
    return restored


def _claim(partial: Path) -> tuple[str, int | None]:
    """The state of the writer of ``partial``: ``"live"`` (it holds the lock), ``"gone"`` (the
    returned fd now holds it) or ``"unlocked"`` (no lock file: written before writers locked,
    or being created right now)."""
    try:
        fd = os.open(partial / LOCK_FILE, os.O_RDWR)
    except FileNotFoundError:
        return "unlocked", None
    except OSError:
        return "live", None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return "live", None
    return "gone", fd


def _age(path: Path) -> float:
    try:
        return time.time() - path.stat().st_mtime
    except FileNotFoundError:
        return 0.0


def _restore(partial: Path, path: Path) -> bool:
    """Move ``partial/replaced`` back to ``path`` if nothing is at the path."""
    replaced = partial / REPLACED
    if path.exists() or path.is_symlink() or not replaced.is_dir():
        return False
    try:
        _rename(replaced, path)
    except FileNotFoundError:  # another process restored it first
        return False
    return True


def _rename(src: Path, dst: Path) -> None:
    """``os.replace`` (one function, so that tests can interrupt a publish between renames)."""
    os.replace(src, dst)


class DatasetWriter:
    """Write transitions chunk by chunk, then publish them as a dataset at ``path``.

    Use as a context manager: ``write(chunk)`` for each chunk (a TensorDict [n] with the
    layout's keys, episodes whole and contiguous), ``consolidate()`` (the arrays, to compute
    statistics from) and ``publish(metadata)``. Leaving the block without ``publish``
    (exception, KeyboardInterrupt) deletes everything written. ``overwrite=True`` replaces
    what is at ``path`` only if it is one of our datasets (``DatasetExistsError`` otherwise).
    """

    #: how the errors of an occupied path tell the user to replace it, or to write elsewhere
    OVERWRITE_HINT = "pass overwrite=True (Hydra: overwrite=true)"
    ELSEWHERE_HINT = "write elsewhere (out_dir=..., dataset.name=...)"

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(os.path.abspath(path))
        check_dataset_name(self.path.name, key=f"DatasetWriter({str(path)!r}): name")
        self.overwrite = overwrite
        recover(self.path, clean=True)
        self._check_target()
        prefix = f".{self.path.name}{PARTIAL}"
        with self._disk_errors():
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=self.path.parent))
        self._lock = os.open(self._tmp / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o600)
        with contextlib.suppress(OSError):  # no flock here: leftovers then are never cleaned
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        self._staged = self._tmp / "dataset"
        self._chunks: list[Path] = []
        self.n_transitions = 0

    def _check_target(self) -> None:
        """Raise ``DatasetExistsError`` unless ``path`` is free or a dataset we may replace."""
        if not (self.path.exists() or self.path.is_symlink()):
            return
        if not self.overwrite:
            raise DatasetExistsError(
                f"{self.path} already exists; delete it or {self.OVERWRITE_HINT} to replace it"
            )
        problem = not_a_dataset(self.path)
        if problem:
            raise DatasetExistsError(
                f"{self.path}: refusing to overwrite it, it is not a dataset ({problem}); move "
                f"or delete it yourself, or {self.ELSEWHERE_HINT}"
            )

    def _disk_errors(self) -> contextlib.AbstractContextManager[None]:
        """A full disk, quota or read-only or forbidden directory as an ``OutputError``
        naming the dataset (leaving the writer's block then deletes its temporary dir)."""
        return output_errors(
            f"the dataset {self.path}",
            "nothing was published and the partial write was deleted; free space or fix the "
            f"permissions of its directory, or {self.ELSEWHERE_HINT}",
        )

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            _restore(self._tmp, self.path)  # an exception between the two renames of publish
            shutil.rmtree(self._tmp, ignore_errors=True)
        finally:
            os.close(self._lock)

    def write(self, chunk: TensorDictBase) -> None:
        """Stream one chunk [n] to a memmap under the temporary directory."""
        if len(chunk) == 0:
            return
        prefix = self._tmp / "chunks" / f"{len(self._chunks):06d}"
        chunk = chunk.select(*KEYS)
        with self._disk_errors():
            require_space(self._tmp, nbytes(chunk))
            out = chunk.memmap_like(prefix)
            preallocate(prefix)
            out.update_(chunk)
        self._chunks.append(prefix)
        self.n_transitions += len(chunk)

    def consolidate(self) -> TensorDict:
        """Concatenate the chunks into the staged dataset's memmap arrays, TensorDict [N]."""
        if not self._chunks:
            raise ValueError("no transitions were written; nothing to publish")
        first = TensorDict.load_memmap(self._chunks[0])
        rows = first[:1].expand(self.n_transitions)
        with self._disk_errors():
            require_space(self._tmp, nbytes(rows))
            out = rows.memmap_like(self._staged)
            preallocate(self._staged)
        start = 0
        for prefix in self._chunks:
            chunk = TensorDict.load_memmap(prefix)
            out[start : start + len(chunk)] = chunk
            start += len(chunk)
            shutil.rmtree(prefix)
        self._chunks = []
        return out

    def publish(self, metadata: dict) -> Path:
        """Checksum the consolidated arrays, write ``metadata.json`` last, move into place."""
        staged = self._staged
        data = TensorDict.load_memmap(staged)
        arrays = {}
        for key in KEYS:
            file = Path(data.get(key).filename)
            tensor = data.get(key)
            arrays[key_name(key)] = {
                "file": str(file.relative_to(staged)),
                "shape": list(tensor.shape),
                "dtype": dtype_name(tensor.dtype),
                "nbytes": tensor.numel() * tensor.element_size(),
                "sha256": sha256_file(file),
            }
        del data, tensor
        record = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            **metadata,
            "n_transitions": self.n_transitions,
            "arrays": arrays,
            "complete": True,
        }
        text = json.dumps(record, indent=2, default=str) + "\n"
        with self._disk_errors():
            (staged / METADATA_FILE).write_text(text)
            _fsync_and_protect(staged)
        self._publish(staged)
        return self.path

    def _publish(self, staged: Path) -> None:
        """Old dataset (if any) -> ``<partial>/replaced``, staged -> path, old -> discarded."""
        self._check_target()  # the path may have changed since __init__
        old = self._tmp / REPLACED
        if self.path.exists():
            _rename(self.path, old)
        try:
            _rename(staged, self.path)
        except BaseException:
            _restore(self._tmp, self.path)
            raise
        _fsync_dir(self.path.parent)
        if old.exists():  # no longer restorable: __exit__ deletes it
            _rename(old, self._tmp / DISCARDED)


def _fsync_dir(path: Path) -> None:
    """Flush a directory's entries (the renames) to disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_and_protect(root: Path) -> None:
    """Flush every file to disk and drop write permission (data files become 0444)."""
    read_only = stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH
    for file in root.rglob("*"):
        if file.is_file():
            with open(file, "rb") as f:
                os.fsync(f.fileno())
            file.chmod(read_only)
