"""Tables I and II (and the OOD per-half table) as numbers, Markdown and LaTeX."""

from __future__ import annotations

from dataclasses import dataclass

from disa_iql.algorithms import algo_label
from disa_iql.reproduce.collect import CellRuns
from disa_iql.reproduce.paper import METRICS, PAPER, TABLE_TITLES
from disa_iql.reproduce.stats import Estimate, bootstrap_ci

#: OOD halves: metric-key prefix of ``evaluate_policy(per_half=True)`` and label
HALVES = (("left_", "seen half (x < 0)"), ("right_", "unseen half (x > 0)"))


@dataclass
class Row:
    """One table row: a label and, per column, our estimate (display units) and the paper's."""

    label: str
    ours: list[Estimate | None]
    paper: list[float | None]
    decimals: int


@dataclass
class Table:
    title: str
    columns: list[str]
    rows: list[Row]


def estimate(runs: CellRuns, metric: str, scale: float, samples: int) -> Estimate | None:
    """Mean and 95% CI of ``metric`` x ``scale`` over the finished seeds (``None``: none)."""
    if not runs.runs:
        return None
    return bootstrap_ci(runs.values(metric) * scale, samples=samples)


def column_labels(columns: list[CellRuns]) -> list[str]:
    """Each column's algorithm, with ``(n of m seeds)`` where some seeds have not finished."""
    return [algo_label(c.cell.algo) + c.seeds_note for c in columns]


def paper_table(task: str, columns: list[CellRuns], samples: int) -> Table:
    """Table I (``in_dist``) or II (``ood``): success rate, average reward, average steps."""
    rows = [
        Row(label, [estimate(c, key, scale, samples) for c in columns],
            [PAPER.get(task, {}).get(c.cell.algo, {}).get(key) for c in columns], decimals)
        for key, label, scale, decimals in METRICS
    ]  # fmt: skip
    return Table(TABLE_TITLES.get(task, task), column_labels(columns), rows)


def half_table(columns: list[CellRuns], samples: int) -> Table:
    """The OOD setting's metrics on each half of the goal set (no paper values: it has none)."""
    rows = [
        Row(f"{label}, {half}", [estimate(c, prefix + key, scale, samples) for c in columns],
            [None] * len(columns), decimals)
        for key, label, scale, decimals in METRICS
        for prefix, half in HALVES
    ]  # fmt: skip
    title = "Table II by half: seen (left, in the data) and unseen (right) goals"
    return Table(title, column_labels(columns), rows)


def format_estimate(
    e: Estimate | None, decimals: int, latex: bool = False, signed: bool = False
) -> str:
    """``mean [low, high]`` (``signed``: with their signs, for differences); the mean alone
    for one seed (its zero-width interval is no CI)."""
    if e is None:
        return "missing"
    fmt = f"{'+' if signed else ''}.{decimals}f"
    if e.n < 2:
        return f"{e.mean:{fmt}}"
    ci = f"[{e.low:{fmt}}, {e.high:{fmt}}]"
    if latex:
        return f"{e.mean:{fmt}} {{\\scriptsize {ci}}}"
    return f"{e.mean:{fmt}} {ci}"


def _paper(value: float | None, decimals: int) -> str:
    return "" if value is None else f"{value:.{decimals}f}"


def to_markdown(table: Table) -> str:
    """Rows ``<metric>, ours`` (mean [95% CI]) and ``<metric>, paper`` for each metric."""
    lines = ["| | " + " | ".join(table.columns) + " |", "|---" + "|---:" * len(table.columns) + "|"]
    for row in table.rows:
        ours = [format_estimate(e, row.decimals) for e in row.ours]
        lines.append(f"| {row.label}, ours | " + " | ".join(ours) + " |")
        if any(p is not None for p in row.paper):
            paper = [_paper(p, row.decimals) for p in row.paper]
            lines.append(f"| {row.label}, paper | " + " | ".join(paper) + " |")
    return "\n".join(lines)


def to_latex(table: Table, label: str) -> str:
    """A booktabs ``table`` environment (needs ``\\usepackage{booktabs}``)."""
    columns = " & ".join(table.columns)
    body = []
    for row in table.rows:
        name = row.label.replace("%", "\\%").replace("<", "$<$").replace(">", "$>$")
        ours = " & ".join(format_estimate(e, row.decimals, latex=True) for e in row.ours)
        body.append(f"{name}, ours & {ours} \\\\")
        if any(p is not None for p in row.paper):
            body.append(f"{name}, paper & " + " & ".join(_paper(p, row.decimals) for p in row.paper)
                        + " \\\\")  # fmt: skip
    caption = table.title.replace("%", "\\%").replace("<", "$<$").replace(">", "$>$")
    return "\n".join([
        "\\begin{table}[t]", "\\centering",
        f"\\caption{{{caption}. Ours: mean over seeds and 95\\% bootstrap CI.}}",
        f"\\label{{{label}}}", "\\begin{tabular}{l" + "r" * len(table.columns) + "}",
        "\\toprule", f" & {columns} \\\\", "\\midrule", *body, "\\bottomrule",
        "\\end{tabular}", "\\end{table}", "",
    ])  # fmt: skip


def table_json(table: Table) -> dict:
    """Plain-data copy of a table (``results/tables.json``)."""

    def value(e: Estimate | None) -> dict | None:
        return None if e is None else {"mean": e.mean, "low": e.low, "high": e.high, "n": e.n}

    return {
        "title": table.title,
        "columns": table.columns,
        "rows": [
            {"label": r.label, "ours": [value(e) for e in r.ours], "paper": r.paper}
            for r in table.rows
        ],  # fmt: skip
    }
