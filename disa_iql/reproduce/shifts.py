"""The harder distribution shifts (``what=shifts``): every algorithm of the profile on the
shift tasks (``in_dist``, ``ood``, ``quarter``, ``radial``), success on the goals the data
covers (seen) and on the others (unseen).

A goal of a run's final evaluation is *seen* when it lies in the run's dataset region
(``task.goal_region`` and ``task.radius_range``, :func:`envs.goals.in_goal_region`; the
training app records ``seen_`` and ``unseen_`` metrics), so the split is the same for every
task: the right half for ``ood``, the three other sectors for ``quarter``; every
goal of ``radial`` (evaluated on the outer ring only) is unseen and ``in_dist`` has none.
The gap is seen minus unseen success of each run, averaged over seeds. Beside them: success
per 90 degree sector on the tasks evaluated per sector (``quarter``), and each penalised
algorithm's difference from the reference algorithm (IQL) per task, with its bootstrap CI.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from disa_iql.algorithms import algorithm_spec
from disa_iql.reproduce.collect import Cell, CellRuns, Run, collect
from disa_iql.reproduce.figures import save_figure
from disa_iql.reproduce.stats import Estimate, bootstrap_ci, bootstrap_diff
from disa_iql.reproduce.tables import format_estimate
from envs.goals import RADIUS_RANGE

PARTS = ("all", "seen", "unseen")
SECTORS = 4  # envs.goals.goal_sector: 0 [0, 90), 1 [90, 180) (quarter's data), 2, 3 degrees


def seen_unseen(run: Run) -> dict[str, float]:
    """Success rate (%) of ``run`` on all, seen and unseen evaluation goals (a part with no
    goal is left out), and ``gap`` = seen - unseen when both exist.

    From the ``seen_`` / ``unseen_`` metrics of the final evaluation; runs from before those
    metrics have them only where the task implies them: all goals seen on the full-annulus
    data of ``in_dist``, the ``left_`` / ``right_`` halves on the left-half data of ``ood``.
    """
    m, task = run.metrics, run.config["task"]
    out = {"all": 100.0 * m["success_rate"]}
    legacy = list(task["radius_range"]) == list(RADIUS_RANGE) and "seen_success_rate" not in m
    if legacy and task["goal_region"] == "full":
        m = {**m, "seen_success_rate": m["success_rate"]}
    elif legacy and task["goal_region"] == "left" and "left_success_rate" in m:
        m = {**m, "seen_success_rate": m["left_success_rate"],
             "unseen_success_rate": m["right_success_rate"]}  # fmt: skip
    for part in ("seen", "unseen"):
        if f"{part}_success_rate" in m:
            out[part] = 100.0 * m[f"{part}_success_rate"]
    if "seen" in out and "unseen" in out:
        out["gap"] = out["seen"] - out["unseen"]
    return out


@dataclass
class ShiftCell:
    """One algorithm on one task: its runs and each run's :func:`seen_unseen`."""

    runs: CellRuns
    parts: list[dict[str, float]]

    def estimate(self, key: str, samples: int) -> Estimate | None:
        values = [p[key] for p in self.parts if key in p]
        return bootstrap_ci(np.array(values), samples=samples) if values else None


def collect_shifts(sweep: Path, tasks: list[str], algos: list[str], penalty: str,
                   seeds: list[int]) -> dict[tuple[str, str], ShiftCell]:  # fmt: skip
    """``(task, algo) -> ShiftCell`` of every finished run of the grid."""
    out = {}
    for task in tasks:
        for algo in algos:
            cell = Cell(task, algo, penalty)
            runs = collect(sweep, [cell], seeds)[cell]
            out[(task, algo)] = ShiftCell(runs, [seen_unseen(r) for r in runs.runs])
    return out


def _label(sc: ShiftCell) -> str:
    """The algorithm's label, with ``(n of m seeds)`` where some seeds have not finished."""
    return algorithm_spec(sc.runs.cell.algo).label + sc.runs.seeds_note


def _cell(sc: ShiftCell, key: str, samples: int) -> str:
    if not sc.runs.runs:
        return "missing"
    e = sc.estimate(key, samples)
    if e is None:
        return "-"
    return format_estimate(e, 1, signed=key == "gap")


def shift_table(found: dict[tuple[str, str], ShiftCell], tasks: list[str], algos: list[str],
                samples: int) -> list[str]:  # fmt: skip
    """Markdown: one row per task and algorithm, success on all / seen / unseen goals and the
    gap (points), mean [95% CI] over seeds."""
    lines = ["| task | algorithm | all goals (%) | seen (%) | unseen (%) | seen - unseen |",
             "|---|---|---:|---:|---:|---:|"]  # fmt: skip
    for task in tasks:
        for algo in algos:
            sc = found[(task, algo)]
            cells = [_cell(sc, k, samples) for k in (*PARTS, "gap")]
            lines.append(f"| {task} | {_label(sc)} | " + " | ".join(cells) + " |")
    return lines


def sector_table(found: dict[tuple[str, str], ShiftCell], tasks: list[str], algos: list[str],
                 samples: int) -> list[str]:  # fmt: skip
    """Markdown: success (%) per sector, mean [95% CI], for the tasks whose runs have the
    ``sector<k>_`` metrics (``task.per_sector``); empty if none has."""
    lines = []
    for task in tasks:
        for algo in algos:
            if not (runs := _sector_runs(found, task, algo)):
                continue
            cells = [format_estimate(e, 1) for e in _sector_estimates(runs, samples)]
            label = _label(found[(task, algo)])
            lines.append(f"| {task} | {label} | " + " | ".join(cells) + " |")
    if not lines:
        return []
    head = " | ".join(f"sector {k} ({90 * k}-{90 * (k + 1)} deg)" for k in range(SECTORS))
    return [f"| task | algorithm | {head} |", "|---|---|" + "---:|" * SECTORS, *lines]


def _sector_runs(found: dict[tuple[str, str], ShiftCell], task: str, algo: str) -> list[Run]:
    """The runs of ``(task, algo)`` if they have per-sector metrics, else none."""
    runs = found[(task, algo)].runs.runs
    return runs if runs and "sector0_success_rate" in runs[0].metrics else []


def _sector_estimates(runs: list[Run], samples: int) -> list[Estimate]:
    """Success (%) per sector over ``runs``, mean and 95% CI, sectors in order."""
    return [bootstrap_ci(np.array([100.0 * r.metrics[f"sector{k}_success_rate"] for r in runs]),
                         samples=samples) for k in range(SECTORS)]  # fmt: skip


def plot_sectors(path: Path, found: dict[tuple[str, str], ShiftCell], task: str,
                 algos: list[str], samples: int) -> Path:  # fmt: skip
    """Success per sector of ``task`` (mean, 95% CI), one bar per algorithm and sector."""
    fig = Figure(figsize=(7, 4))
    ax = fig.subplots()
    shown = [a for a in algos if _sector_runs(found, task, a)]
    width, x = 0.8 / max(1, len(shown)), np.arange(SECTORS)
    for k, algo in enumerate(shown):
        runs = _sector_runs(found, task, algo)
        est = _sector_estimates(runs, samples)
        err = np.array([[e.mean - e.low, e.high - e.mean] for e in est]).T
        spec = algorithm_spec(algo)
        ax.bar(x + (k - (len(shown) - 1) / 2) * width, [e.mean for e in est], width, yerr=err,
               capsize=2, color=spec.color, label=spec.label)  # fmt: skip
    ax.set_xticks(x, [f"sector {s}\n{90 * s}-{90 * (s + 1)} deg" for s in range(SECTORS)])
    ax.set(ylabel="success rate (%)", ylim=(0, 105),
           title=f"{task}: success per sector (mean, 95% CI)")  # fmt: skip
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def difference_table(found: dict[tuple[str, str], ShiftCell], tasks: list[str],
                     algos: list[str], reference: str, samples: int) -> list[str]:  # fmt: skip
    """Markdown: each penalised algorithm minus ``reference`` per task, on all and on unseen
    goals, in points (mean difference over seeds, bootstrap 95% CI); empty without both."""
    penalised = [a for a in algos if algorithm_spec(a).penalised]
    if reference not in algos or not penalised:
        return []
    ref_label = algorithm_spec(reference).label
    lines = ["| task | difference | all goals (points) | unseen (points) |", "|---|---|---:|---:|"]
    for task in tasks:
        for algo in penalised:
            cells = []
            for part in ("all", "unseen"):
                a, b = ([p[part] for p in found[(task, x)].parts if part in p]
                        for x in (algo, reference))  # fmt: skip
                e = bootstrap_diff(np.array(a), np.array(b), samples) if a and b else None
                cells.append("-" if e is None else format_estimate(e, 1, signed=True))
            label = f"{algorithm_spec(algo).label} - {ref_label}"
            lines.append(f"| {task} | {label} | " + " | ".join(cells) + " |")
    return lines


def plot(path: Path, found: dict[tuple[str, str], ShiftCell], tasks: list[str],
         algos: list[str], samples: int) -> Path:  # fmt: skip
    """Shift severity: per task, each algorithm's success on seen (hollow) and unseen (filled)
    goals (mean, 95% CI); tasks in the order given (mildest shift first)."""
    fig = Figure(figsize=(2.2 * len(tasks) + 2, 4.2))
    ax = fig.subplots()
    width = 0.8 / len(algos)
    x = np.arange(len(tasks))
    for k, algo in enumerate(algos):
        spec = algorithm_spec(algo)
        pos = x + (k - (len(algos) - 1) / 2) * width
        for part, style in (("seen", dict(fill=False, hatch="//")), ("unseen", dict())):
            est = [found[(t, algo)].estimate(part, samples) for t in tasks]
            mean = np.array([np.nan if e is None else e.mean for e in est])
            err = np.array([[0, 0] if e is None else [e.mean - e.low, e.high - e.mean]
                            for e in est]).T  # fmt: skip
            offset = -width / 4 if part == "seen" else width / 4
            ax.bar(pos + offset, mean, width / 2, yerr=err, capsize=2, edgecolor=spec.color,
                   color=spec.color, label=f"{spec.label} {part}", **style)  # fmt: skip
    ax.set_xticks(x, tasks)
    ax.set(ylabel="success rate (%)", title="Shift severity: success on seen (hatched) and "
           "unseen (filled) goals (mean, 95% CI)")  # fmt: skip
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=len(algos), loc="lower left")
    return save_figure(fig, path)


def write_runs_csv(path: Path, found: dict[tuple[str, str], ShiftCell]) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "algo", "seed", *PARTS, "gap"])
        for (task, algo), sc in found.items():
            for run, parts in zip(sc.runs.runs, sc.parts, strict=True):
                writer.writerow(
                    [task, algo, run.seed, *(parts.get(k, "") for k in (*PARTS, "gap"))]
                )
    return path


def write_shifts(out: Path, header: list[str], found: dict[tuple[str, str], ShiftCell],
                 tasks: list[str], algos: list[str], samples: int, notes: list[str],
                 reference: str = "iql") -> Path:  # fmt: skip
    """``SHIFTS.md`` (tables, figure) and ``shifts_runs.csv`` in ``out``; the penalised
    algorithms are compared with ``reference``."""
    out.mkdir(parents=True, exist_ok=True)
    figure = plot(out / "figures" / "shift_severity.png", found, tasks, algos, samples)
    lines = [*header, "## Seen and unseen goals", "",
             "Seen: evaluation goals inside the task's dataset region (`ood`: the left half; "
             "`quarter`: sector 1, x < 0 and y > 0; `radial`: r in [0.3, 0.55] m, and its "
             "evaluation covers only [0.55, 0.8] m, so every goal is unseen). The gap is each "
             "run's seen minus unseen success, in points.", "",
             *shift_table(found, tasks, algos, samples), "",
             f"![shift severity]({figure.relative_to(out)})", ""]  # fmt: skip
    if sectors := sector_table(found, tasks, algos, samples):
        lines += ["## Success per sector", "", "Sector 1 holds the data of `quarter`.", "",
                  *sectors, ""]  # fmt: skip
        for task in tasks:
            if any(_sector_runs(found, task, a) for a in algos):
                png = plot_sectors(out / "figures" / f"sectors_{task}.png", found, task, algos,
                                   samples)  # fmt: skip
                lines += [f"![{task} per sector]({png.relative_to(out)})", ""]
    if diffs := difference_table(found, tasks, algos, reference, samples):
        lines += ["## Penalised minus reference", "",
                  "Difference of the seed means, with the percentile-bootstrap 95% CI of the "
                  "difference (seeds resampled independently); resolved where it excludes 0.", "",
                  *diffs, ""]  # fmt: skip
    lines += notes
    write_runs_csv(out / "shifts_runs.csv", found)
    report = out / "SHIFTS.md"
    report.write_text("\n".join(lines))
    return report
