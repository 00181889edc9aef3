"""Data quality under shift, the D4RL way: every algorithm on the ``expert``, ``medium``,
``medium-replay`` and ``medium-expert`` datasets of each task (``docs/design.md`` section
4.2), success on all, seen and unseen goals, the IQL family's advantage-weight ESS, and an
rliable aggregate over all cells (IQM, P(X > reference)). ``expert`` is the profile's own
dataset, so its cells are the runs other studies already made."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from disa_iql.algorithms import algo_label
from disa_iql.study import SEEN, SUCCESS, UNSEEN, Arm, Study, StudyOptions, register_study
from disa_iql.study.aggregate import aggregate_table
from disa_iql.study.launch import dataset_command, run_command
from disa_iql.study.render import line_figure, md_table
from disa_iql.study.results import Results
from disa_iql.study.specs.baselines import diagnostics


@dataclass
class QualityOptions(StudyOptions):
    tasks: list[str] | None = field(default_factory=lambda: ["in_dist", "ood", "quarter"])
    algos: list[str] | None = field(default_factory=lambda: ["td3_bc", "disa_iql", "iql", "bc"])
    qualities: list[str] = field(
        default_factory=lambda: ["expert", "medium", "medium-replay", "medium-expert"]
    )
    only_on: dict[str, list[str]] = field(default_factory=lambda: {"in_dist": ["medium-replay"]})
    variants: dict[str, list[str]] = field(
        default_factory=lambda: {"ensemble": ["penalty=ensemble"]}
    )
    variant_of: str = "disa_iql"  # the algorithm the variants change
    reference: str = "iql"  # P(X > reference) in the aggregate


@register_study
class Quality(Study):
    name = "quality"
    title = "Data quality under shift: expert, medium, medium-replay, medium-expert"
    Options = QualityOptions

    def qualities(self, o, task: str) -> list[str]:
        return [q for q in o.qualities if q in o.only_on.get(task, o.qualities)]

    def arms(self, ctx) -> list[Arm]:
        o, arms = ctx.options, []
        for q in o.qualities:
            tasks = tuple(t for t in ctx.tasks if q in self.qualities(o, t))
            data = () if q == "expert" else (f"task.dataset=${{data_dir}}/${{task.name}}-{q}",)
            arms.append(Arm(q, data, tasks))
            for v, extra in o.variants.items():
                arms.append(Arm(f"{q}, {v}", (*data, *extra), tasks, (o.variant_of,)))
        return arms

    def prepare(self, ctx) -> None:
        """Generate the quality datasets ``data_dir`` lacks (``expert``: the engine's)."""
        data_dir = Path(ctx.profile.data_dir).resolve()
        for task in [] if ctx.report_only else ctx.tasks:
            for q in self.qualities(ctx.options, task):
                if q != "expert" and not (data_dir / f"{task}-{q}" / "metadata.json").exists():
                    run_command(dataset_command(task, ctx.profile.episodes, data_dir, q))

    def rows(self, r: Results, task: str) -> list[tuple[str, str, str]]:
        """(label, algorithm, arm suffix) of each table row: the algorithms, then the variants."""
        o = r.ctx.options
        rows = [(algo_label(a), a, "") for a in r.ctx.algos]
        return rows + [
            (f"{algo_label(o.variant_of)} ({v})", o.variant_of, f", {v}") for v in o.variants
        ]

    def report(self, r: Results) -> list[str]:
        o, lines, cells = r.ctx.options, [], {}
        for task in r.ctx.tasks:
            qs = self.qualities(o, task)
            head = [
                "algorithm",
                *(f"{q} {m.label} (%)" for q in qs for m in (SUCCESS, SEEN, UNSEEN)),
                "ESS " + " / ".join(qs),
            ]
            body = []
            for label, algo, suffix in self.rows(r, task):
                found = [r.cell(q + suffix, task, algo) for q in qs]
                cells.update({(label, task, q): c for q, c in zip(qs, found, strict=True)})
                ess = " / ".join(diagnostics(c, "weight_ess") or "-" for c in found)
                body.append(
                    [
                        label,
                        *(r.text(c, m, note=True) for c in found for m in (SUCCESS, SEEN, UNSEEN)),
                        ess,
                    ]
                )
            lines += [f"## {task}", "", *md_table(head, body), ""]
        png = line_figure(r, cells, (SEEN, UNSEEN), r.out / "figures" / "quality.png")
        lines += [f"![success against data quality]({png.relative_to(r.out)})", ""]
        return lines + aggregate_table(r, cells, SUCCESS, algo_label(o.reference))
