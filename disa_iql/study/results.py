"""A study's finished runs, cell by cell, with their estimates and contrasts (95% bootstrap
CIs over seeds) and how a report writes them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from disa_iql.study.records import CellRuns
from disa_iql.study.spec import Context, Contrast, Metric
from disa_iql.study.stats import Estimate, bootstrap_ci, bootstrap_contrast


def format_estimate(
    e: Estimate | None, decimals: int, latex: bool = False, signed: bool = False
) -> str:
    """``mean [low, high]`` (``signed``: with their signs, for differences); the mean alone
    for one seed (its zero-width interval is no CI); ``missing`` for none."""
    if e is None:
        return "missing"
    fmt = f"{'+' if signed else ''}.{decimals}f"
    if e.n < 2:
        return f"{e.mean:{fmt}}"
    ci = f"[{e.low:{fmt}}, {e.high:{fmt}}]"
    if latex:
        return f"{e.mean:{fmt}} {{\\scriptsize {ci}}}"
    return f"{e.mean:{fmt}} {ci}"


class Results:
    """The cells of a study (``(arm, task, algo)`` -> :class:`CellRuns`, algorithms by
    registry name) and their statistics, ``samples`` bootstrap resamples each; ``out``: the
    study's results directory."""

    def __init__(
        self, ctx: Context, cells: dict[tuple[str, str, str], CellRuns], samples: int, out: Path
    ) -> None:
        self.ctx, self.cells, self.samples, self.out = ctx, cells, samples, out

    def cell(self, arm: str, task: str, algo: str) -> CellRuns | None:
        """The cell, ``None`` where the study has none (an arm not run on that task)."""
        return self.cells.get((arm, task, algo))

    def of(
        self, arm: str | None = None, task: str | None = None, algo: str | None = None
    ) -> list[CellRuns]:
        """The cells matching every given coordinate, in the study's order."""
        return [
            c
            for (a, t, g), c in self.cells.items()
            if arm in (None, a) and task in (None, t) and algo in (None, g)
        ]

    def values(self, cell: CellRuns | None, metric: Metric) -> np.ndarray:
        """``metric`` (display units) of every finished run of ``cell`` that has it, [n]."""
        found = [] if cell is None else [metric.of(r.metrics) for r in cell.runs]
        return np.array([v for v in found if v is not None], dtype=np.float64)

    def estimate(self, cell: CellRuns | None, metric: Metric) -> Estimate | None:
        """Mean and 95% CI of ``metric`` over the cell's seeds; ``None`` without values."""
        values = self.values(cell, metric)
        return bootstrap_ci(values, samples=self.samples) if values.size else None

    def text(self, cell: CellRuns | None, metric: Metric, note: bool = False) -> str:
        """:meth:`estimate` as a table cell (``not run``: no such cell; ``-``: runs without
        that metric), with the cell's ``(n of m seeds)`` when ``note``."""
        if cell is None:
            return "not run"
        if not cell.runs:
            return "missing"
        e = self.estimate(cell, metric)
        return ("-" if e is None else format_estimate(e, metric.decimals)) + (
            cell.seeds_note if note else ""
        )

    def combine(
        self, terms: list[tuple[CellRuns | None, float]], metric: Metric
    ) -> Estimate | None:
        """Bootstrap of ``sum_k w_k mean(cell_k)`` (independent cells); ``None`` where a cell
        lacks values. A cell that appears with opposite weights cancels exactly."""
        if any(cell is None for cell, _ in terms):
            return None
        weights: dict[tuple, tuple[CellRuns, float]] = {}  # runs -> (cell, summed weight)
        for cell, w in terms:
            key = tuple(r.path for r in cell.runs) or (id(cell),)
            weights[key] = (cell, weights.get(key, (cell, 0.0))[1] + w)
        used = [(c, w) for c, w in weights.values() if w != 0.0]
        groups = [self.values(c, metric) for c, _ in used]
        if not used or any(g.size == 0 for g in groups):
            return None
        return bootstrap_contrast(groups, [w for _, w in used], samples=self.samples)

    def diff(self, a: CellRuns | None, b: CellRuns | None, metric: Metric) -> Estimate | None:
        """``mean(a) - mean(b)`` with its 95% CI (seeds resampled independently)."""
        return self.combine([(a, 1.0), (b, -1.0)], metric)

    def contrast(self, c: Contrast, task: str, metric: Metric) -> Estimate | None:
        """A :class:`Contrast` of the cells of ``task``."""
        terms = [(self.cell(arm, task, algo), w) for (arm, algo), w in c.terms]
        return self.combine(terms, metric)
