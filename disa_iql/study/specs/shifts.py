"""The harder distribution shifts (issue 12): every algorithm of the profile on ``in_dist``,
``ood``, ``quarter`` and ``radial``, success on the goals the data covers (seen) and on the
others (unseen).

A goal of a run's final evaluation is *seen* when it lies in the run's dataset region
(``task.goal_region`` and ``task.radius_range``, :func:`envs.goals.in_goal_region`): the left
half for ``ood``, sector 1 for ``quarter``; every goal of ``radial`` (evaluated on the outer
ring only) is unseen and ``in_dist`` has none. The gap is seen minus unseen success of each
run. Beside them: success per 90 degree sector where the task scores sectors (``quarter``),
and each penalised algorithm minus the reference algorithm per task, with its 95% CI.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from matplotlib.figure import Figure

from disa_iql.algorithms import ALGORITHMS, algorithm_spec
from disa_iql.study import SEEN, SUCCESS, UNSEEN, Metric, Study, StudyOptions, register_study
from disa_iql.study.render import bar_panel, md_table, save_figure
from disa_iql.study.results import Results, format_estimate


def _gap(m: dict[str, float]) -> float | None:
    if "seen_success_rate" in m and "unseen_success_rate" in m:
        return 100.0 * m["seen_success_rate"] - 100.0 * m["unseen_success_rate"]
    return None


PARTS = (replace(SUCCESS, label="all goals"), SEEN, UNSEEN)
GAP = Metric("gap", "seen - unseen", "points", derive=_gap)
SECTORS = [replace(SUCCESS, key=f"sector{k}_success_rate", label=f"sector {k}") for k in range(4)]


@dataclass
class ShiftsOptions(StudyOptions):
    tasks: list[str] | None = field(default_factory=lambda: ["in_dist", "ood", "quarter", "radial"])
    reference: str = "iql"  # the penalised algorithms are compared with it


@register_study
class Shifts(Study):
    name = "shifts"
    title = "Harder distribution shifts: seen and unseen goals"
    Options = ShiftsOptions

    def report(self, r: Results) -> list[str]:
        tasks, order = r.ctx.tasks, list(ALGORITHMS)
        algos = sorted({c.algo for c in r.cells.values()}, key=order.index)
        rows = []
        for task in tasks:
            for algo in algos:
                c = r.cell("defaults", task, algo)
                label = algorithm_spec(algo).label + c.seeds_note
                cells = [r.text(c, m) for m in PARTS]
                gap = r.estimate(c, GAP)
                cells.append(
                    r.text(c, GAP) if gap is None else format_estimate(gap, 1, signed=True)
                )
                rows.append([task, label, *cells])
        head = ["task", "algorithm", "all goals (%)", "seen (%)", "unseen (%)", "seen - unseen"]
        figure = self.severity(r, tasks, algos)
        lines = [
            "## Seen and unseen goals",
            "",
            "Seen: evaluation goals inside the task's dataset region (`ood`: the left half; "
            "`quarter`: sector 1, x < 0 and y > 0; `radial`: r in [0.3, 0.55] m, and its "
            "evaluation covers only [0.55, 0.8] m, so every goal is unseen). The gap is "
            "each run's seen minus unseen success, in points.",
            "",
            *md_table(head, rows, left=2),
            "",
            f"![shift severity]({figure})",
            "",
        ]
        sectors = [
            (t, a)
            for t in tasks
            for a in algos
            if r.values(r.cell("defaults", t, a), SECTORS[0]).size
        ]
        if sectors:
            head = [
                "task",
                "algorithm",
                *(f"sector {k} ({90 * k}-{90 * (k + 1)} deg)" for k in range(4)),
            ]
            rows = [
                [
                    t,
                    algorithm_spec(a).label + r.cell("defaults", t, a).seeds_note,
                    *(r.text(r.cell("defaults", t, a), m) for m in SECTORS),
                ]
                for t, a in sectors
            ]
            lines += [
                "## Success per sector",
                "",
                "Sector 1 holds the data of `quarter`.",
                "",
                *md_table(head, rows, left=2),
                "",
            ]
            for task in dict.fromkeys(t for t, _ in sectors):
                shown = [a for t, a in sectors if t == task]
                fig = Figure(figsize=(7, 4))
                ax = fig.subplots()
                series = {
                    algorithm_spec(a).label: [
                        r.estimate(r.cell("defaults", task, a), m) for m in SECTORS
                    ]
                    for a in shown
                }
                colors = {algorithm_spec(a).label: algorithm_spec(a).color for a in shown}
                bar_panel(
                    ax,
                    [f"sector {s}\n{90 * s}-{90 * (s + 1)} deg" for s in range(4)],
                    series,
                    colors=colors,
                )
                ax.set(
                    ylabel="success rate (%)",
                    ylim=(0, 105),
                    title=f"{task}: success per sector (mean, 95% CI)",
                )
                png = save_figure(fig, r.out / "figures" / f"sectors_{task}.png")
                lines += [f"![{task} per sector]({png.relative_to(r.out)})", ""]
        ref = r.ctx.options.reference
        penalised = [a for a in algos if algorithm_spec(a).penalised]
        if ref in algos and penalised:
            rows = [
                [
                    task,
                    f"{algorithm_spec(a).label} - {algorithm_spec(ref).label}",
                    *(
                        format_estimate(d, 1, signed=True)
                        if (
                            d := r.diff(
                                r.cell("defaults", task, a), r.cell("defaults", task, ref), m
                            )
                        )
                        else "-"
                        for m in (SUCCESS, UNSEEN)
                    ),
                ]
                for task in tasks
                for a in penalised
            ]
            lines += [
                "## Penalised minus reference",
                "",
                "Difference of the seed means, with the percentile-bootstrap 95% CI of the "
                "difference (seeds resampled independently); resolved where it excludes 0.",
                "",
                *md_table(
                    ["task", "difference", "all goals (points)", "unseen (points)"], rows, left=2
                ),
                "",
            ]
        return lines

    def severity(self, r: Results, tasks: list[str], algos: list[str]) -> str:
        """Per task, each algorithm's success on seen (hatched) and unseen goals (mean, 95% CI);
        tasks in the order given (mildest shift first). Returns the figure's path."""
        fig = Figure(figsize=(2.2 * len(tasks) + 2, 4.2))
        ax = fig.subplots()
        series, colors, styles = {}, {}, {}
        for algo in algos:
            spec = algorithm_spec(algo)
            for m in (SEEN, UNSEEN):
                name = f"{spec.label} {m.label}"
                series[name] = [r.estimate(r.cell("defaults", t, algo), m) for t in tasks]
                colors[name] = spec.color
                styles[name] = (
                    {"fill": False, "hatch": "//", "edgecolor": spec.color} if m is SEEN else {}
                )
        bar_panel(ax, tasks, series, colors=colors, styles=styles)
        ax.set(
            ylabel="success rate (%)",
            title="Shift severity: success on seen (hatched) and unseen (filled) goals "
            "(mean, 95% CI)",
        )
        ax.legend(fontsize=7, ncol=len(algos), loc="lower left")
        return str(save_figure(fig, r.out / "figures" / "shift_severity.png").relative_to(r.out))
