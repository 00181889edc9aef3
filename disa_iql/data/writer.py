"""Atomic, streamed dataset writes: chunks -> temporary sibling dir -> ``os.replace``.

Nothing appears at the final path until every array is written, checksummed and
``metadata.json`` (with ``"complete": true``) exists; an exception or Ctrl-C removes the
temporary directory, and a killed process leaves only a hidden ``.<name>.partial-*``
directory that has no ``metadata.json`` and so never opens.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path
from types import TracebackType

from tensordict import TensorDict, TensorDictBase

from disa_iql.data.layout import FORMAT, FORMAT_VERSION, KEYS, METADATA_FILE, dtype_name, key_name


def sha256_file(path: Path, block: int = 1 << 22) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while data := f.read(block):
            digest.update(data)
    return digest.hexdigest()


class DatasetWriter:
    """Write transitions chunk by chunk, then publish them as a dataset at ``path``.

    Use as a context manager: ``write(chunk)`` for each chunk (a TensorDict [n] with the
    layout's keys, episodes whole and contiguous), ``consolidate()`` (the arrays, to compute
    statistics from) and ``publish(metadata)``. Leaving the block without ``publish``
    (exception, KeyboardInterrupt) deletes everything written.
    """

    def __init__(self, path: str | Path, overwrite: bool = False) -> None:
        self.path = Path(path).absolute()
        if self.path.exists() and not overwrite:
            raise FileExistsError(
                f"{self.path} already exists; delete it or pass overwrite=True "
                "(Hydra: overwrite=true) to replace it"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        prefix = f".{self.path.name}.partial-"
        self._tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=self.path.parent))
        self._staged = self._tmp / "dataset"
        self._chunks: list[Path] = []
        self.n_transitions = 0

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        shutil.rmtree(self._tmp, ignore_errors=True)

    def write(self, chunk: TensorDictBase) -> None:
        """Stream one chunk [n] to a memmap under the temporary directory."""
        if len(chunk) == 0:
            return
        prefix = self._tmp / "chunks" / f"{len(self._chunks):06d}"
        chunk.select(*KEYS).memmap(prefix)
        self._chunks.append(prefix)
        self.n_transitions += len(chunk)

    def consolidate(self) -> TensorDict:
        """Concatenate the chunks into the staged dataset's memmap arrays, TensorDict [N]."""
        if not self._chunks:
            raise ValueError("no transitions were written; nothing to publish")
        first = TensorDict.load_memmap(self._chunks[0])
        out = first[:1].expand(self.n_transitions).memmap_like(self._staged)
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
        (staged / METADATA_FILE).write_text(text)
        _fsync_and_protect(staged)
        self._publish(staged)
        return self.path

    def _publish(self, staged: Path) -> None:
        old = None
        if self.path.exists():
            old = self._tmp / "replaced"
            os.replace(self.path, old)
        os.replace(staged, self.path)
        if old is not None:
            shutil.rmtree(old)


def _fsync_and_protect(root: Path) -> None:
    """Flush every file to disk and drop write permission (data files become 0444)."""
    read_only = stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH
    for file in root.rglob("*"):
        if file.is_file():
            with open(file, "rb") as f:
                os.fsync(f.fileno())
            file.chmod(read_only)
