"""Finished runs of a grid, read back from their run directories (``results.json``,
``config.json``, ``metrics.json``, ``eval/trajectories.npz``)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from disa_iql.algorithms import run_tag
from disa_iql.errors import UserError
from disa_iql.train.config import upgrade_config


class RunFileError(UserError, ValueError):
    """A finished run's file that cannot be read, or final metrics that are not finite."""


@dataclass(frozen=True)
class Cell:
    """One column of a table in one setting: an algorithm (with its penalty, for a penalised
    one) on a task."""

    task: str
    algo: str  # the algorithm's registry name (``algo.name``), e.g. ``cql`` for ``cql_fast``
    penalty: str  # ignored for algorithms without a penalty

    def run_dir(self, sweep_dir: Path, seed: int) -> Path:
        return sweep_dir / self.task / f"{run_tag(self.algo, self.penalty)}_seed{seed}"


@dataclass
class Run:
    """The outputs of one finished run."""

    seed: int
    path: Path
    metrics: dict[str, float]  # final evaluation (500 goals): success_rate, average_return, ...
    curve: list[dict[str, float]]  # periodic evaluations: step, eval_success_rate, ...
    train_s: float  # its share of the last launch's training wall time (s)
    config: dict[str, Any]  # the run's resolved config (``config.json``, today's layout)
    stacked: bool = False  # trained with other seeds in one job (``seeds=[...]``)


@dataclass
class CellRuns:
    cell: Cell
    runs: list[Run] = field(default_factory=list)
    missing: list[int] = field(default_factory=list)  # seeds without a finished run

    def values(self, metric: str) -> np.ndarray:
        """``metric`` of every finished seed, [n_runs]."""
        return np.array([r.metrics[metric] for r in self.runs], dtype=np.float64)

    @property
    def seeds_note(self) -> str:
        """``" (n of m seeds)"`` where some seeds have not finished, else ``""``: a report
        marks a partial cell so its CI (a point, with one seed) is not read as a full one."""
        if not self.runs or not self.missing:
            return ""
        return f" ({len(self.runs)} of {len(self.runs) + len(self.missing)} seeds)"


def read_json(file: Path) -> Any:
    """``file`` parsed; a :class:`RunFileError` naming it and its run when it cannot be read."""
    try:
        return json.loads(file.read_text())
    except (OSError, ValueError) as error:
        raise RunFileError(
            f"{file}: unreadable ({error}) in run {file.parent.name}; restore it, or delete "
            f"{file.parent} to train that run again"
        ) from None


def finite_metrics(results_file: Path, metrics: Any) -> dict[str, float]:
    """The ``metrics`` of ``results_file``; a :class:`RunFileError` naming the run unless every
    one is a finite number."""
    if isinstance(metrics, dict):
        bad = {k: v for k, v in metrics.items() if not _finite_number(v)}
    else:
        bad = {"metrics": metrics}
    if bad:
        raise RunFileError(
            f"{results_file}: metrics {bad} of run {results_file.parent.name} are not finite "
            f"numbers; delete {results_file.parent} to train that run again"
        )
    return metrics


def _finite_number(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def read_curve(metrics_json: Path) -> list[dict[str, float]]:
    """The periodic-evaluation rows of a run's ``metrics.json`` (steps ascending)."""
    if not metrics_json.exists():
        return []
    rows = read_json(metrics_json)
    return [
        {k: v for k, v in r.items() if k == "step" or k.startswith("eval_")}
        for r in rows
        if "eval_success_rate" in r
    ]


def read_run(path: Path, seed: int) -> Run | None:
    """The run in ``path``, or ``None`` when it has not finished (no ``results.json``)."""
    results_file = path / "results.json"
    if not results_file.exists():
        return None
    results: dict[str, Any] = read_json(results_file)
    metrics = finite_metrics(results_file, results.get("metrics"))
    timing, stacked = results.get("timing", {}), results.get("stacked_seeds") or [seed]
    return Run(seed, path, metrics, read_curve(path / "metrics.json"),
               float(timing.get("train_s_this_launch", 0.0)) / len(stacked),
               upgrade_config(read_json(path / "config.json")),
               stacked=len(stacked) > 1)  # fmt: skip


def collect(sweep_dir: Path, cells: list[Cell], seeds: list[int]) -> dict[Cell, CellRuns]:
    """The finished runs of every cell and seed (unfinished ones listed as missing)."""
    out: dict[Cell, CellRuns] = {}
    for cell in cells:
        found = CellRuns(cell)
        for seed in seeds:
            run = read_run(cell.run_dir(sweep_dir, seed), seed)
            if run is None:
                found.missing.append(seed)
            else:
                found.runs.append(run)
        out[cell] = found
    return out


def load_trajectories(run: Run) -> dict[str, np.ndarray]:
    """The final evaluation's episodes of ``run`` (``goals`` [E, 2], ``com`` [E, T+1, 2],
    ``success`` [E], ...; metres)."""
    with np.load(run.path / "eval" / "trajectories.npz") as data:
        return {k: data[k] for k in data.files}
