"""The paper's Tables I and II (docs/design.md section 9; 500 test goals each) and the OOD
table by half: every algorithm of the profile on ``in_dist`` and ``ood``, ours (mean, 95% CI)
beside the paper's values, with LaTeX copies, a reading of which of the paper's pairwise
orderings we reproduce, and the goal-region, training-curve and trajectory figures."""

from __future__ import annotations

from dataclasses import dataclass, replace

from disa_iql.algorithms import ALGORITHMS, algo_label
from disa_iql.study import RETURN, STEPS, SUCCESS, Study, StudyOptions, register_study, verdict
from disa_iql.study.records import CellRuns
from disa_iql.study.render import latex_table, md_table, run_setting
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.spec import resolved
from disa_iql.study.specs.figures import plot_goal_regions, plot_training_curves, plot_trajectories

#: the table rows: success in %, reward and steps
METRICS = (replace(SUCCESS, label="success rate"), RETURN, STEPS)
HALVES = (("seen_", "seen half (x < 0)"), ("unseen_", "unseen half (x > 0)"))
TITLES = {
    "in_dist": (
        "table1_in_dist",
        "Table I: in-distribution (full-annulus data, full-annulus goals)",
    ),
    "ood": ("table2_ood", "Table II: out-of-distribution (left-half data, full-annulus goals)"),
}
#: PAPER[task][algo][metric key], in display units (success rate in %)
PAPER = {
    "in_dist": {
        "bc": {"success_rate": 99.2, "average_return": 42.3, "average_steps": 36},
        "cql": {"success_rate": 65.8, "average_return": 3.7, "average_steps": 91},
        "iql": {"success_rate": 93.3, "average_return": 34.0, "average_steps": 50},
        "disa_iql": {"success_rate": 100.0, "average_return": 42.5, "average_steps": 37},
    },
    "ood": {
        "bc": {"success_rate": 58.8, "average_return": 6.5, "average_steps": 86},
        "cql": {"success_rate": 33.2, "average_return": -22.5, "average_steps": 118},
        "iql": {"success_rate": 75.8, "average_return": 17.1, "average_steps": 76},
        "disa_iql": {"success_rate": 91.2, "average_return": 27.9, "average_steps": 59},
    },
}
#: the paper's protocol, for the list of this profile's deviations
PAPER_SETUP = {"episodes": 50_000, "steps": 60_000, "seeds": 5, "cql_actions": 50}


@dataclass
class TablesOptions(StudyOptions):
    trajectory_episodes: int = 12  # episodes per panel of the trajectory figure


def deviations(profile, seeds: list[int], cells: list[CellRuns]) -> list[str]:
    """How this profile differs from the paper's protocol (read from the runs' configs)."""
    out = []
    if profile["episodes"] != PAPER_SETUP["episodes"]:
        out.append(f"{profile['episodes']:,} episodes per dataset (paper: 50,000)")
    steps = run_setting(cells, "experiment.steps")
    if steps is not None and steps != PAPER_SETUP["steps"]:
        out.append(f"{steps:,} gradient steps per run (paper: 60,000)")
    if len(seeds) != PAPER_SETUP["seeds"]:
        out.append(f"{len(seeds)} seeds (our paper profile: 5)")
    if (rate := run_setting(cells, "experiment.learning_rate")) is not None:
        out.append(
            f"every Adam learning rate {rate:g} (paper: 1e-4 for BC, IQL and DiSA-IQL, "
            "3e-4 for CQL), to make up for the shorter schedule"
        )
    actions = run_setting([c for c in cells if c.algo == "cql"], "algo.num_random")
    if actions is not None and actions != PAPER_SETUP["cql_actions"]:
        out.append(f"CQL samples {actions} actions per state and source (paper: 50), for CPU time")
    for key, value in (("algo.hidden_sizes", [256, 256]), ("experiment.batch_size", 256)):
        if (actual := run_setting(cells, key)) not in (None, value):
            out.append(f"{key} = {actual} (paper: {value})")
    return out


def reading(r: Results, task: str, cells: list[CellRuns]) -> list[str]:
    """Generated: our success-rate ordering against the paper's, which of its pairwise wins
    we see (each with the CI of our difference), and the gap to each of its values."""
    ours = {c.algo: e for c in cells if (e := r.estimate(c, SUCCESS)) is not None}
    paper = {k: PAPER[task][k]["success_rate"] for k in ours if k in PAPER.get(task, {})}
    if not paper:
        return [f"No paper values to compare with for task {task!r}."]
    by = {c.algo: c for c in cells}

    def order(values: dict[str, float]) -> list[str]:
        return sorted(values, key=values.get, reverse=True)

    def names(algos: list[str]) -> str:
        return " > ".join(algo_label(a) for a in algos)

    paper_order, our_order = order(paper), order({k: ours[k].mean for k in paper})
    same = "the same as" if paper_order == our_order else "different from"
    lines = [
        f"Success-rate ordering: ours {names(our_order)}; paper {names(paper_order)} "
        f"({same} the paper's)."
    ]
    reproduced = separated = pairs = 0
    for i, a in enumerate(paper_order):
        for b in paper_order[i + 1 :]:
            d = r.diff(by[a], by[b], SUCCESS)
            wins, pairs = ours[a].mean > ours[b].mean, pairs + 1
            reproduced += wins
            separated += wins and resolved(d)
            outcome = "reproduced" if wins else "**not reproduced**"
            lines.append(
                f"{algo_label(a)} above {algo_label(b)} (paper {paper[a]:.1f} vs "
                f"{paper[b]:.1f} %): {outcome} ({ours[a].mean:.1f} vs {ours[b].mean:.1f} %, "
                f"difference {format_estimate(d, 1, signed=True)}: {verdict(d)})."
            )
    gaps = ", ".join(f"{algo_label(a)} {ours[a].mean - paper[a]:+.1f}" for a in paper_order)
    lines.append(f"Our success rate minus the paper's, in points: {gaps}.")
    summary = (
        f"**{reproduced} of the paper's {pairs} pairwise success-rate orderings "
        f"reproduced**, {separated} of them resolved (the 95% CI of our difference "
        "excludes 0)."
    )
    return [summary, *lines]


def table(r: Results, task: str, cells: list[CellRuns], out, label: str, halves: bool) -> list[str]:
    """The table of ``task`` (``halves``: its metrics on the seen and unseen half) in
    Markdown, and its LaTeX copy written to ``out/<label>.tex``."""
    head = ["", *(algo_label(c.algo) + c.seeds_note for c in cells)]
    rows, latex = [], []
    parts = HALVES if halves else (("", ""),)
    for m in METRICS:
        for prefix, part in parts:
            metric = replace(m, key=prefix + m.key)
            name = f"{m.label}{' (%)' if m.unit else ''}" + (f", {part}" if part else "")
            ests = [r.estimate(c, metric) for c in cells]
            rows.append([f"{name}, ours", *(format_estimate(e, m.decimals) for e in ests)])
            latex.append([rows[-1][0], *(format_estimate(e, m.decimals, latex=True) for e in ests)])
            paper = [PAPER.get(task, {}).get(c.algo, {}).get(m.key) for c in cells]
            if not halves and any(p is not None for p in paper):
                values = ["" if p is None else f"{p:.{m.decimals}f}" for p in paper]
                rows.append([f"{name}, paper", *values])
                latex.append(rows[-1])
    title = TITLES.get(task, (None, task))[1]
    if halves:
        title = "Table II by half: seen (left, in the data) and unseen (right) goals"
    (out / f"{label}.tex").write_text(
        latex_table(title, head, latex, f"tab:{label.split('_', 1)[1]}")
    )
    return [
        f"## {title}",
        "",
        *md_table(head, rows),
        "",
        f"LaTeX: [`{label}.tex`]({label}.tex).",
        "",
    ]


@register_study
class Tables(Study):
    name = "tables"
    title = "Reproduction of DiSA-IQL, Tables I and II"
    Options = TablesOptions

    def report(self, r: Results) -> list[str]:
        order = list(ALGORITHMS)  # the registry's order: BC, CQL, IQL, DiSA-IQL
        by_task = {t: sorted(r.of(task=t), key=lambda c: order.index(c.algo)) for t in r.ctx.tasks}
        devs = deviations(r.ctx.profile, r.ctx.seeds, [c for v in by_task.values() for c in v])
        lines = [
            "## Deviations from the paper's protocol",
            "",
            *([f"- {d}" for d in devs] or ["None."]),
            "",
        ]
        for task, cells in by_task.items():
            label = TITLES.get(task, (f"table_{task}",))[0]
            lines += [
                *table(r, task, cells, r.out, label, False),
                "Reading:",
                "",
                *(f"- {x}" for x in reading(r, task, cells)),
                "",
            ]
        if "ood" in by_task:
            lines += table(r, "ood", by_task["ood"], r.out, "table2_ood_halves", True)
            for c in by_task["ood"]:
                seen, unseen = (
                    r.estimate(c, replace(SUCCESS, key=f"{p}success_rate"))
                    for p in ("seen_", "unseen_")
                )
                if seen is not None and unseen is not None:
                    lines.append(
                        f"- {algo_label(c.algo)}: {seen.mean:.1f} % on the seen half, "
                        f"{unseen.mean:.1f} % on the unseen half (gap "
                        f"{seen.mean - unseen.mean:+.1f} points)."
                    )
            lines.append("")
        figures = r.out / "figures"
        paths = {
            "goal regions of both settings": plot_goal_regions(
                figures / "goal_regions.png", [t for t in by_task if t in TITLES], n_goals=500
            ),
            "training curves (periodic evaluation on the first test goals)": plot_training_curves(
                figures / "training_curves.png", by_task
            ),
            "trajectories of each algorithm in each setting": plot_trajectories(
                figures / "trajectories.png", by_task, r.ctx.options.trajectory_episodes
            ),
        }
        lines += ["## Figures", ""]
        for caption, path in paths.items():
            if path is not None:
                rel = path.relative_to(r.out)
                lines += [f"### {caption.capitalize()}", "", f"![{caption}]({rel})", ""]
        return lines
