"""What every run saves next to its outputs: code version, config, metrics (JSON/CSV)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
from pathlib import Path
from typing import Any

from disa_iql import __version__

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


def write_json(path: str | Path, data: Any) -> Path:
    """Write JSON atomically (temporary file + rename): a crash never leaves half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)
    return path


class MetricsTable:
    """Append-only CSV of metric rows (columns fixed by the first row) with a JSON copy."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.rows: list[dict[str, Any]] = []

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(dict(row))
        fields = list(self.rows[0])
        for r in self.rows[1:]:
            fields += [k for k in r if k not in fields]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            writer.writerows(self.rows)
        os.replace(tmp, self.path)
        write_json(self.path.with_suffix(".json"), self.rows)
