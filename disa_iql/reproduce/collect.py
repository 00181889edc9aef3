"""Finished runs of a grid, read back from their run directories (``results.json``,
``config.json``, ``metrics.json``, ``eval/trajectories.npz``)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from disa_iql.algorithms import run_tag
from disa_iql.train.config import upgrade_config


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


def read_curve(metrics_json: Path) -> list[dict[str, float]]:
    """The periodic-evaluation rows of a run's ``metrics.json`` (steps ascending)."""
    if not metrics_json.exists():
        return []
    rows = json.loads(metrics_json.read_text())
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
    results: dict[str, Any] = json.loads(results_file.read_text())
    timing, stacked = results.get("timing", {}), results.get("stacked_seeds") or [seed]
    return Run(seed, path, results["metrics"], read_curve(path / "metrics.json"),
               float(timing.get("train_s_this_launch", 0.0)) / len(stacked),
               upgrade_config(json.loads((path / "config.json").read_text())),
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
