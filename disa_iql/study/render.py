"""The report of a study, ``<results_dir>/<name>/``: ``REPORT.md`` (the header, the study's
body, the hand-written ``NOTES.md`` appended), ``runs.jsonl`` (one line per finished run) and
``figures/``; the table, LaTeX and bar-chart primitives every study's body is made of."""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from disa_iql.algorithms import algo_label
from disa_iql.runinfo import code_version, machine
from disa_iql.study.records import CellRuns
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.spec import Contrast, Metric, verdict
from disa_iql.study.stats import Estimate


def display_path(path: Path | str) -> str:
    """``path`` relative to the working directory when inside it (reports stay portable)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1) -> list[str]:
    """A Markdown table: ``left`` columns left-aligned, the others (numbers) right-aligned."""
    align = "|---" * left + "|---:" * (len(head) - left) + "|"
    lines = [f"| {' | '.join(head)} |", align, *(f"| {' | '.join(r)} |" for r in rows)]
    return [line.replace("|  |", "| |") for line in lines]


def tex(text: str) -> str:
    """``text`` with LaTeX's special characters of our labels escaped."""
    return text.replace("%", "\\%").replace("<", "$<$").replace(">", "$>$")


def latex_table(
    caption: str, head: Sequence[str], rows: Sequence[Sequence[str]], label: str
) -> str:
    """A booktabs ``table`` environment (needs ``\\usepackage{booktabs}``)."""
    body = [" & ".join([tex(row[0]), *row[1:]]) + " \\\\" for row in rows]
    return "\n".join(
        [
            "\\begin{table}[t]",
            "\\centering",
            f"\\caption{{{tex(caption)}. Ours: mean over seeds and 95\\% bootstrap CI.}}",
            f"\\label{{{label}}}",
            "\\begin{tabular}{l" + "r" * (len(head) - 1) + "}",
            "\\toprule",
            " & ".join(head) + " \\\\",
            "\\midrule",
            *body,
            "\\bottomrule",
            "\\end{tabular}",
            "\\end{table}",
            "",
        ]
    )


def save_figure(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def bar_panel(
    ax: Axes,
    labels: Sequence[str],
    series: dict[str, Sequence[Estimate | None]],
    horizontal: bool = False,
    colors: dict[str, str | None] | None = None,
    styles: dict[str, dict[str, Any]] | None = None,
) -> None:
    """Grouped bars with 95% CI whiskers: one group per label, one bar per series (its
    colour and matplotlib style by name)."""
    width = 0.8 / max(1, len(series))
    x = np.arange(len(labels))[::-1] if horizontal else np.arange(len(labels))
    for k, (name, estimates) in enumerate(series.items()):
        mean = np.array([np.nan if e is None else e.mean for e in estimates])
        err = np.array(
            [[0, 0] if e is None else [e.mean - e.low, e.high - e.mean] for e in estimates]
        ).T.reshape(2, -1)
        pos = x + (k - (len(series) - 1) / 2) * width * (-1 if horizontal else 1)
        style = {"color": (colors or {}).get(name), **(styles or {}).get(name, {})}
        if horizontal:
            ax.barh(pos, mean, width, xerr=err, capsize=3, label=name, **style)
        else:
            ax.bar(pos, mean, width, yerr=err, capsize=3, label=name, **style)
    (ax.set_yticks if horizontal else ax.set_xticks)(x, labels)
    ax.grid(axis="x" if horizontal else "y", alpha=0.3)
    ax.legend(fontsize=8)


def bar_figure(
    path: Path,
    labels: Sequence[str],
    series: dict[str, Sequence[Estimate | None]],
    ylabel: str,
    title: str,
    **kwargs: Any,
) -> Path:
    """One :func:`bar_panel` as a figure file."""
    fig = Figure(figsize=(max(6.0, 1.4 * len(labels) + 2), 4))
    ax = fig.subplots()
    bar_panel(ax, labels, series, **kwargs)
    ax.set(ylabel=ylabel, title=title)
    return save_figure(fig, path)


def line_figure(
    r: Results,
    cells: dict[tuple[str, str, str], CellRuns | None],
    metrics: Sequence[Metric],
    path: Path,
) -> Path:
    """One panel per task and metric: each label's mean (95% CI bars) against the third
    coordinate of ``cells`` keys ``(label, task, x)``, in their order (e.g. data quality)."""
    tasks = list(dict.fromkeys(k[1] for k in cells))
    fig = Figure(figsize=(3.6 * len(metrics), 3.0 * len(tasks)))
    axes = np.asarray(fig.subplots(len(tasks), len(metrics), squeeze=False))
    for row, task in enumerate(tasks):
        xs = list(dict.fromkeys(k[2] for k in cells if k[1] == task))
        for col, metric in enumerate(metrics):
            ax = axes[row, col]
            for label in dict.fromkeys(k[0] for k in cells):
                est = [r.estimate(cells.get((label, task, x)), metric) for x in xs]
                mean = [np.nan if e is None else e.mean for e in est]
                err = [[0, 0] if e is None else [e.mean - e.low, e.high - e.mean] for e in est]
                ax.errorbar(
                    range(len(xs)), mean, yerr=np.array(err).T, capsize=3, marker="o", label=label
                )
            ax.set_xticks(range(len(xs)), xs, fontsize=8)
            ax.set(title=f"{task}: {metric.label}", ylabel=metric.title, ylim=(-5, 105))
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    return save_figure(fig, path)


def run_setting(cells: Sequence[CellRuns], key: str) -> Any:
    """``key`` (dotted) of the first finished run's resolved config."""
    for c in cells:
        for r in c.runs:
            node: Any = r.config
            for part in key.split("."):
                node = node.get(part) if isinstance(node, dict) else None
            return node
    return None


def learner_setup(cells: Sequence[CellRuns]) -> str:
    """Policy head per algorithm and the preprocessing, read from the runs' configs."""
    heads: dict[str, set[str]] = {}
    preprocess: set[str] = set()
    for c in cells:
        for r in c.runs:
            if "algo" not in r.config:  # an external runner's run
                continue
            heads.setdefault(c.algo, set()).add(str(r.config["algo"].get("policy_head")))
            if p := r.config.get("preprocess"):
                preprocess.add(
                    f"observations {p['observation']}, rewards {p['reward']}, "
                    f"time limits {p['time_limit']}"
                )
    if not heads:
        return ""
    names = ", ".join(f"{algo_label(a)} {'/'.join(sorted(h))}" for a, h in heads.items())
    return f"policy heads {names}; " + ("; ".join(sorted(preprocess)) or "preprocessing unknown")


def header(title: str, r: Results, wall_s: float) -> list[str]:
    """Title and provenance: command, profile, code version, machine, wall time, the runs and
    the evaluation protocol, the missing runs."""
    ctx, p, cells = r.ctx, r.ctx.profile, list(r.cells.values())
    runs = [run for c in cells for run in c.runs]
    compute = sum(x.train_s for x in runs) / 60
    timing = f"Training time summed over the runs' last launches: {compute:.1f} min"
    if stacked := sum(x.stacked for x in runs):
        timing += (
            f" ({stacked} runs trained seed-stacked, `seeds=[...]`: each counts its "
            "share of its job's time)"
        )
    goals = run_setting(cells, "experiment.final_eval_goals")
    which = (
        "the paper's 500 fixed test goals"
        if goals in (None, 500)
        else (f"the first {goals} of the paper's 500 fixed test goals")
    )
    steps = run_setting(cells, "experiment.eval_max_steps") or 150
    n = len(ctx.seeds)
    estimate = (
        "Ours: one seed per cell, so no confidence interval."
        if n < 2
        else f"Ours: mean over {n} seeds and the 95% percentile-bootstrap confidence interval "
        "of that mean (coarse with few seeds: never wider than [min, max] over seeds); a "
        "difference has the CI of independent resamples of its sides."
    )
    missing = [f"{c.arm} {c.task}/{c.algo} seeds {c.missing}" for c in cells if c.missing]
    setup = learner_setup(cells)
    stores = ", ".join(f"`{display_path(s)}`" for s in ctx.stores)
    lines = [
        f"# {title}",
        "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `{ctx.command}` "
        f"(profile `{p['name']}`), code version `{code_version()}`, in {wall_s / 60:.1f} min.",
        "",
        f"Machine: {machine()}.",
        "",
        f"Runs: {len(runs)} finished, found in {stores} "
        f"(experiment `{p['experiment']}`, seeds {list(ctx.seeds)}, datasets in "
        f"`{p['data_dir']}` with {p['episodes']:,} episodes each). {timing}.",
        "",
        f"Evaluation: {which} (seed 3407), deterministic policy, at most {steps} steps, raw "
        f"env rewards; failures count {steps} steps. {estimate}",
        "",
        *([f"Learner setup (docs/baselines.md): {setup}.", ""] if setup else []),
    ]
    if missing:
        lines += ["**Missing runs** (cells marked `missing`): " + "; ".join(missing), ""]
    return lines


def notes(out: Path) -> list[str]:
    """The hand-written commentary ``out/NOTES.md`` (kept across regenerations), if any."""
    path = out / "NOTES.md"
    if not path.exists():
        return []
    return [
        "## Notes (hand-written, `NOTES.md`; check them against the numbers above)",
        "",
        path.read_text().strip(),
        "",
    ]


def write_runs(path: Path, r: Results) -> Path:
    """``runs.jsonl``: one line per finished run (its cell, seed, directory, final metrics)."""
    with path.open("w") as f:
        for c in r.cells.values():
            for run in c.runs:
                row = {
                    "arm": c.arm,
                    "task": c.task,
                    "algo": c.algo,
                    "seed": run.seed,
                    "run": display_path(run.path),
                    "train_s": round(run.train_s, 1),
                    "metrics": run.metrics,
                }
                f.write(json.dumps(row) + "\n")
    return path


def write_report(title: str, body: list[str], r: Results, out: Path, wall_s: float) -> Path:
    """``REPORT.md`` (the header, ``body``, the notes) and ``runs.jsonl`` in ``out``."""
    report = out / "REPORT.md"
    report.write_text("\n".join([*header(title, r, wall_s), *body, *notes(out)]))
    write_runs(out / "runs.jsonl", r)
    return report


def default_report(r: Results, metrics: Sequence[Metric], contrasts: list[Contrast]) -> list[str]:
    """Per task: every cell's metrics, the study's contrasts with their verdicts (the
    generated reading) and a bar chart of the first metric per arm and algorithm."""
    out, lines = r.out, []
    for task in r.ctx.tasks:
        cells = r.of(task=task)
        if not cells:
            continue
        head = ["arm", "algorithm", *(m.title for m in metrics)]
        rows = [
            [c.arm, algo_label(c.algo) + c.seeds_note, *(r.text(c, m) for m in metrics)]
            for c in cells
        ]
        lines += [f"## {task}", "", *md_table(head, rows, left=2), ""]
        if contrasts := contrasts:
            metric = metrics[0]
            found = [(c.label, r.contrast(c, task, metric)) for c in contrasts]
            rows = [
                [label, format_estimate(e, metric.decimals, signed=True), verdict(e)]
                for label, e in found
            ]
            lines += md_table(["contrast", f"{metric.title}, difference", "95% CI"], rows)
            lines += [""]
        arms = list(dict.fromkeys(c.arm for c in cells))
        series = {
            algo_label(a): [r.estimate(r.cell(arm, task, a), metrics[0]) for arm in arms]
            for a in dict.fromkeys(c.algo for c in cells)
        }
        png = bar_figure(
            out / "figures" / f"{task}.png",
            arms,
            series,
            metrics[0].title,
            f"{task}: {metrics[0].title} (mean, 95% CI)",
        )
        lines += [f"![{task}]({png.relative_to(out)})", ""]
    return lines
