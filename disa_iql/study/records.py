"""Finished runs read back from their run directories (``results.json``, ``config.json``,
``metrics.json``, ``eval/trajectories.npz``), their metrics in one vocabulary."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from disa_iql.errors import UserError
from disa_iql.train.config import upgrade_config
from envs.goals import RADIUS_RANGE

#: metric-key prefixes of a part of the evaluation goals (the others are of all goals)
PARTS = ("left_", "right_", "seen_", "unseen_", "sector")


class RunFileError(UserError, ValueError):
    """A finished run's file that cannot be read, or final metrics that are not finite."""


@dataclass
class Run:
    """The outputs of one finished run."""

    seed: int
    path: Path
    metrics: dict[str, float]  # final evaluation: success_rate, seen_success_rate, ...
    curve: list[dict[str, float]]  # periodic evaluations: step, eval_success_rate, ...
    train_s: float  # its share of the last launch's training wall time (s)
    config: dict[str, Any]  # the run's resolved config (``config.json``, today's layout)
    stacked: bool = False  # trained with other seeds in one job (``seeds=[...]``)
    steps: int = 0  # gradient steps trained in the last launch


@dataclass
class CellRuns:
    """The runs of one cell of a study: an arm's algorithm (registry name) on a task."""

    arm: str
    task: str
    algo: str
    runs: list[Run] = field(default_factory=list)
    missing: list[int] = field(default_factory=list)  # seeds without a finished run

    @property
    def seeds_note(self) -> str:
        """``" (n of m seeds)"`` where some seeds have not finished, else ``""``: a report
        marks a partial cell so its CI (a point, with one seed) is not read as a full one."""
        if not self.runs or not self.missing:
            return ""
        return f" ({len(self.runs)} of {len(self.runs) + len(self.missing)} seeds)"


def seen_unseen(metrics: dict[str, float], task: dict[str, Any]) -> dict[str, float]:
    """``metrics`` in today's vocabulary, the one place that maps older records: ``seen_`` /
    ``unseen_`` (the goals inside / outside the dataset's region) replace the ``left_`` /
    ``right_`` halves. Records from before ``seen_`` have it where the task implies it: the
    left half on the left-half data of ``ood``, every goal on the full annulus of ``in_dist``."""
    out = {k: v for k, v in metrics.items() if not k.startswith(("left_", "right_"))}
    if any(k.startswith(("seen_", "unseen_")) for k in metrics):
        return out
    annulus = list(task.get("radius_range", RADIUS_RANGE)) == list(RADIUS_RANGE)
    if annulus and task.get("goal_region") == "full":
        out |= {f"seen_{k}": v for k, v in metrics.items() if not k.startswith(PARTS)}
    elif annulus and task.get("goal_region") == "left":
        for old, new in (("left_", "seen_"), ("right_", "unseen_")):
            out |= {new + k[len(old) :]: v for k, v in metrics.items() if k.startswith(old)}
    return out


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


def read_rows(run: Run | Path) -> list[dict[str, Any]]:
    """The logged rows of a run's ``metrics.json`` (losses and evaluations; [] without it)."""
    path = (run.path if isinstance(run, Run) else run) / "metrics.json"
    return read_json(path) if path.exists() else []


def read_run(path: Path, seed: int) -> Run | None:
    """The training app's run in ``path``, or ``None`` when it has not finished (no
    ``results.json``)."""
    results_file = path / "results.json"
    if not results_file.exists():
        return None
    results: dict[str, Any] = read_json(results_file)
    config = upgrade_config(read_json(path / "config.json"))
    metrics = seen_unseen(
        finite_metrics(results_file, results.get("metrics")), config.get("task", {})
    )
    curve = [
        {k: v for k, v in r.items() if k == "step" or k.startswith("eval_")}
        for r in read_rows(path)
        if "eval_success_rate" in r
    ]
    timing, stacked = results.get("timing", {}), results.get("stacked_seeds") or [seed]
    trained = results.get("steps", 0) - results.get("resumed_from", 0)
    return Run(
        seed,
        path,
        metrics,
        curve,
        float(timing.get("train_s_this_launch", 0.0)) / len(stacked),
        config,
        stacked=len(stacked) > 1,
        steps=trained,
    )


def load_trajectories(run: Run) -> dict[str, np.ndarray] | None:
    """The final evaluation's episodes of ``run`` (``goals`` [E, 2], ``com`` [E, T+1, 2],
    ``success`` [E], ...; metres); ``None`` where they are not kept (committed records)."""
    path = run.path / "eval" / "trajectories.npz"
    if not path.exists():
        return None
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
