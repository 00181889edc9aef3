"""Data quality under shift, the D4RL way (``docs/design.md`` 4.2): success on all, seen and
unseen goals per quality (``expert``: the profile's data), ESS, rliable IQM and P(X > IQL)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from disa_iql.algorithms import algo_label
from disa_iql.study import SEEN, SUCCESS, UNSEEN, Arm, Study, StudyOptions, register_study
from disa_iql.study.aggregate import aggregate_table
from disa_iql.study.launch import dataset_command, run_command
from disa_iql.study.render import line_figure, md_table
from disa_iql.study.results import Results
from disa_iql.study.spec import Context
from disa_iql.study.specs.baselines import diagnostics

QUALITIES = ["expert", "medium", "medium-replay", "medium-expert"]
VARIANTS = {
    "ensemble": ["algo=disa_iql", "penalty=ensemble"],
    "return_range": ["algo=iql", "preprocess.reward=return_range"],
}


def dataset_name(task: str, quality: str) -> str:
    """The dataset of ``task`` at ``quality``, a folder of ``profile.data_dir``: ``<task>``
    (``expert``: the task's own data), else ``<task>-<quality>``."""
    return task if quality == "expert" else f"{task}-{quality}"


def dataset_overrides(quality: str) -> tuple[str, ...]:
    """The training overrides that point every task at its ``quality`` dataset (none for
    ``expert``, so those runs are the other studies')."""
    return () if quality == "expert" else (f"task.dataset=${{data_dir}}/${{task.name}}-{quality}",)


def generate_missing(ctx: Context, quality: str, tasks: list[str]) -> None:
    """Generate the ``quality`` datasets of ``tasks`` that ``profile.data_dir`` lacks
    (``expert``: the engine's own datasets, nothing here)."""
    data_dir = Path(ctx.profile.data_dir).resolve()
    names = {t: dataset_name(t, quality) for t in tasks}
    missing = [t for t, name in names.items() if not (data_dir / name / "metadata.json").exists()]
    if quality != "expert" and missing:
        run_command(dataset_command(missing, ctx.profile.episodes, data_dir, quality))


@dataclass
class QualityOptions(StudyOptions):
    tasks: list[str] | None = field(default_factory=lambda: ["in_dist", "ood", "quarter"])
    algos: list[str] | None = field(default_factory=lambda: ["td3_bc", "disa_iql", "iql", "bc"])
    qualities: list[str] = field(default_factory=lambda: list(QUALITIES))
    only_on: dict[str, list[str]] = field(default_factory=lambda: {"in_dist": ["medium-replay"]})
    variants: dict[str, list[str]] = field(default_factory=lambda: dict(VARIANTS))  # algo= first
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
            data = dataset_overrides(q)
            arms.append(Arm(q, data, tasks))
            for v, (algo, *extra) in o.variants.items():
                arms.append(Arm(f"{q}, {v}", (*data, *extra), tasks, (algo.removeprefix("algo="),)))
        return arms

    def prepare(self, ctx) -> None:
        for q in [] if ctx.report_only else ctx.options.qualities:
            generate_missing(ctx, q, [t for t in ctx.tasks if q in self.qualities(ctx.options, t)])

    def rows(self, r: Results) -> list[tuple[str, str, str]]:  # (label, algorithm, arm suffix)
        variants = [(v, ov[0].removeprefix("algo=")) for v, ov in r.ctx.options.variants.items()]
        rows = [(algo_label(a), a, "") for a in r.ctx.algos]
        return rows + [(f"{algo_label(a)} ({v})", a, f", {v}") for v, a in variants]

    def report(self, r: Results) -> list[str]:
        o, cells, metrics = r.ctx.options, {}, (SUCCESS, SEEN, UNSEEN)
        lines = ["ESS: advantage-weight effective sample size, batch fraction (1: BC).", ""]
        for task in r.ctx.tasks:
            body = []
            for q in self.qualities(o, task):
                for label, algo, suffix in self.rows(r):
                    c = cells[(label, task, q)] = r.cell(q + suffix, task, algo)
                    found = [r.text(c, m, note=True) for m in metrics]
                    body.append([q, label, *found, diagnostics(c, "weight_ess") or "-"])
            head = ["data", "algorithm", *(m.title for m in metrics), "ESS"]
            lines += [f"## {task}", "", *md_table(head, body, left=2), ""]
        png = line_figure(r, cells, (SEEN, UNSEEN), r.out / "figures" / "quality.png")
        figure = [f"![success against data quality]({png.relative_to(r.out)})", ""]
        return [*lines, *figure, *aggregate_table(r, cells, SUCCESS, algo_label(o.reference))]
