"""What every run saves next to its outputs: code version, machine, config, metrics
(JSON/CSV), and the names a run directory is made of (:func:`check_name`)."""

from __future__ import annotations

import csv
import json
import os
import platform
import secrets
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from disa_iql import __version__
from disa_iql.errors import ConfigError

REPO_ROOT = Path(__file__).resolve().parents[1]


def _git(*args: str) -> str:
    """Output of ``git <args>`` run in the repository, stripped."""
    out = subprocess.run(
        ["git", *args], cwd=REPO_ROOT, capture_output=True, text=True, check=True, timeout=10
    )
    return out.stdout.strip()


def code_version() -> str:
    """``<package version>+g<commit>[-dirty]`` when run from a git checkout, else the version."""
    try:
        commit = _git("rev-parse", "--short=12", "HEAD")
        dirty = _git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return __version__
    return f"{__version__}+g{commit}{'-dirty' if dirty else ''}"


def cpu_model() -> str:
    """The CPU model name (``/proc/cpuinfo``; ``platform.processor()`` where there is none)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def check_name(key: str, value: object) -> str:
    """``value`` as a name that becomes one directory of a run or sweep path (``task.name``,
    ``experiment.name``...): not empty, no path separator, no ``..``; else a ConfigError."""
    name = str(value)
    if not name.strip() or "/" in name or "\\" in name or ".." in name or "\0" in name:
        raise ConfigError(
            f"{key}={name!r} is not a valid name: it becomes a directory under runs/ or "
            "multirun/, so it must be non-empty, without '/', '\\' or '..'; e.g. "
            f"{key}=my_{key.rsplit('.', 1)[-1]}"
        )
    return name


def temporary_path(path: Path) -> Path:
    """A temporary file beside ``path`` of this writer only (pid and random suffix), to be
    renamed over ``path``: concurrent writers never share one."""
    return path.with_name(f"{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")


def replace_atomically(path: Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a :func:`temporary_path` and rename it over ``path`` (the
    temporary file is removed if ``write`` fails)."""
    tmp = temporary_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def native_cpu_bf16() -> bool:
    """Whether this CPU has bf16 matmul instructions (AMX tiles or AVX512-BF16). Without
    them PyTorch's bf16 GEMM is a fallback an order of magnitude slower than fp32
    (BENCHMARKS.md: 14x on an AVX2 AMD EPYC), and training uses :mod:`disa_iql.precision`."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def machine() -> str:
    """CPU model, core count, CPU bf16 support, OS and torch version of this machine."""
    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    bf16 = "native" if native_cpu_bf16() else "emulated"
    return (
        f"{cpu_model()}, {os.cpu_count()} cores (CPU bf16 {bf16}), {gpu}; "
        f"{platform.system()} {platform.release()}; Python {platform.python_version()}, "
        f"torch {torch.__version__}"
    )


def write_json(path: str | Path, data: Any) -> Path:
    """Write JSON atomically (temporary file + rename): a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, indent=2, default=str)
    return replace_atomically(path, lambda tmp: tmp.write_text(text))


class MetricsTable:
    """Append-only CSV of metric rows (columns fixed by the first row) with a JSON copy.

    ``rows``: the rows of a resumed run (the files are rewritten with them by :meth:`write`).
    """

    def __init__(self, path: str | Path, rows: list[dict[str, Any]] | None = None) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = [dict(r) for r in rows or []]

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(dict(row))
        self.write()

    def write(self) -> None:
        """Write the CSV and its JSON copy with the rows so far (atomically)."""
        if not self.rows:
            return
        fields = list(self.rows[0])
        for r in self.rows[1:]:
            fields += [k for k in r if k not in fields]

        def write(tmp: Path) -> None:
            with tmp.open("w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=fields)
                writer.writeheader()
                writer.writerows(self.rows)

        replace_atomically(self.path, write)
        write_json(self.path.with_suffix(".json"), self.rows)
