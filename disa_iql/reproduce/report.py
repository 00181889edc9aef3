"""``REPORT.md`` (Tables I and II, the per-half table, figures, a reading of the numbers) and
``ABLATION.md``, with their LaTeX, CSV and JSON copies."""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from disa_iql.algorithms import algo_label
from disa_iql.reproduce.collect import CellRuns
from disa_iql.reproduce.figures import (
    plot_ablation,
    plot_goal_regions,
    plot_training_curves,
    plot_trajectories,
)
from disa_iql.reproduce.paper import PAPER
from disa_iql.reproduce.stats import Estimate
from disa_iql.reproduce.tables import (
    Table,
    estimate,
    format_estimate,
    half_table,
    paper_table,
    table_json,
    to_latex,
    to_markdown,
)
from disa_iql.runinfo import code_version, machine, write_json

#: the paper's protocol, for the list of this profile's deviations
PAPER_SETUP = {"episodes": 50_000, "steps": 60_000, "seeds": 5, "cql_actions": 50}


@dataclass
class ReportContext:
    """What the report says about how it was made."""

    profile: dict[str, Any]  # the resolved profile config
    command: str
    seeds: list[int]  # the seeds of this grid (``profile.seeds`` or ``profile.ablation_seeds``)
    sweep_dir: Path
    grid_timing: dict[str, Any] | None  # last training step: wall_s, finished, command


def display_path(path: Path) -> str:
    """``path`` relative to the working directory when inside it (reports stay portable)."""
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def write_runs_csv(path: Path, cells: list[CellRuns]) -> Path:
    """One row per finished run: identity, final metrics and training time."""
    rows = [
        {"task": c.cell.task, "algo": c.cell.algo, "penalty": c.cell.penalty, "seed": r.seed,
         "train_s": round(r.train_s, 1), **r.metrics, "run_dir": display_path(r.path)}
        for c in cells for r in c.runs
    ]  # fmt: skip
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    return path


def run_setting(cells: list[CellRuns], key: str) -> Any:
    """``key`` (dotted) of the first finished run's resolved config."""
    for c in cells:
        for r in c.runs:
            node: Any = r.config
            for part in key.split("."):
                node = node.get(part) if isinstance(node, dict) else None
            return node
    return None


def learner_setup(cells: list[CellRuns]) -> str:
    """Policy head per algorithm and the preprocessing, as read from the runs' configs (e.g.
    ``BC deterministic, IQL gaussian_tanh_mean; observations standardize, ...``)."""
    heads: dict[str, set[str]] = {}
    preprocess: set[str] = set()
    for c in cells:
        for r in c.runs:
            heads.setdefault(c.cell.algo, set()).add(
                str(r.config.get("algo", {}).get("policy_head"))
            )
            p = r.config.get("preprocess")
            if p:
                preprocess.add(f"observations {p['observation']}, rewards {p['reward']}, "
                               f"time limits {p['time_limit']}")  # fmt: skip
    if not heads:
        return ""
    names = ", ".join(f"{algo_label(a)} {'/'.join(sorted(h))}" for a, h in heads.items())
    return f"policy heads {names}; " + ("; ".join(sorted(preprocess)) or "preprocessing unknown")


def deviations(profile: dict[str, Any], seeds: list[int], cells: list[CellRuns]) -> list[str]:
    """How this profile differs from the paper's protocol (read from the runs' configs)."""
    out = []
    if profile["episodes"] != PAPER_SETUP["episodes"]:
        out.append(f"{profile['episodes']:,} episodes per dataset (paper: 50,000)")
    steps = run_setting(cells, "experiment.steps")
    if steps is not None and steps != PAPER_SETUP["steps"]:
        out.append(f"{steps:,} gradient steps per run (paper: 60,000)")
    if len(seeds) != PAPER_SETUP["seeds"]:
        out.append(f"{len(seeds)} seeds (our paper profile: 5)")
    rate = run_setting(cells, "experiment.learning_rate")
    if rate is not None:
        out.append(f"every Adam learning rate {rate:g} (paper: 1e-4 for BC, IQL and DiSA-IQL, "
                   "3e-4 for CQL), to make up for the shorter schedule")  # fmt: skip
    cql = [c for c in cells if c.cell.algo == "cql"]
    actions = run_setting(cql, "algo.num_random")
    if actions is not None and actions != PAPER_SETUP["cql_actions"]:
        out.append(f"CQL samples {actions} actions per state and source (paper: 50), "
                   "for CPU time")  # fmt: skip
    for key, value in (("algo.hidden_sizes", [256, 256]), ("experiment.batch_size", 256)):
        actual = run_setting(cells, key)
        if actual is not None and actual != value:
            out.append(f"{key} = {actual} (paper: {value})")
    return out


def _order(values: dict[str, float]) -> list[str]:
    return sorted(values, key=values.get, reverse=True)


def reading(task: str, cells: list[CellRuns], samples: int) -> list[str]:
    """Plain statements comparing our success rates with the paper's, generated from the numbers:
    the ordering, which of the paper's pairwise wins we see (and whether the 95% CIs separate
    them), and the gap to each of the paper's values."""
    ours = {c.cell.algo: estimate(c, "success_rate", 100.0, samples) for c in cells}
    ours = {k: v for k, v in ours.items() if v is not None}
    paper = {k: PAPER[task][k]["success_rate"] for k in ours if k in PAPER.get(task, {})}
    if not paper:
        return [f"No paper values to compare with for task {task!r}."]

    def names(order: list[str]) -> str:
        return " > ".join(algo_label(a) for a in order)

    lines, reproduced, separated, pairs = [], 0, 0, 0
    paper_order, our_order = _order(paper), _order({k: ours[k].mean for k in paper})
    same = "the same as" if paper_order == our_order else "different from"
    lines.append(f"Success-rate ordering: ours {names(our_order)}; paper {names(paper_order)} "
                 f"({same} the paper's).")  # fmt: skip
    for i, a in enumerate(paper_order):
        for b in paper_order[i + 1 :]:
            ea, eb = ours[a], ours[b]
            wins = ea.mean > eb.mean
            one_seed = min(ea.n, eb.n) < 2  # a zero-width interval separates nothing
            apart = not one_seed and (ea.low > eb.high if wins else eb.low > ea.high)
            pairs += 1
            reproduced += wins
            separated += wins and apart
            values = f"{ea.mean:.1f} vs {eb.mean:.1f} %"
            if ea.mean == eb.mean:
                verdict = f"**not reproduced**: tied at {ea.mean:.1f} %"
            elif one_seed:
                outcome = "reproduced" if wins else "**not reproduced**"
                verdict = f"{outcome} ({values}, one seed: no CI, not resolved)"
            elif wins:
                overlap = "overlap: not resolved"
                verdict = f"reproduced ({values}, CIs {'separate' if apart else overlap})"
            else:
                verdict = f"**not reproduced** ({values}, CIs {'separate' if apart else 'overlap'})"
            lines.append(f"{algo_label(a)} above {algo_label(b)} "
                         f"(paper {paper[a]:.1f} vs {paper[b]:.1f} %): {verdict}.")  # fmt: skip
    gaps = ", ".join(f"{algo_label(a)} {ours[a].mean - paper[a]:+.1f}" for a in paper_order)
    lines.append(f"Our success rate minus the paper's, in points: {gaps}.")
    summary = (f"**{reproduced} of the paper's {pairs} pairwise success-rate orderings "
               f"reproduced**, {separated} of them with separated 95% CIs.")  # fmt: skip
    return [summary, *lines]


def half_reading(cells: list[CellRuns], samples: int) -> list[str]:
    """Seen vs unseen half of the OOD setting: the generalisation gap of each algorithm."""
    lines = []
    for c in cells:
        seen = estimate(c, "left_success_rate", 100.0, samples)
        unseen = estimate(c, "right_success_rate", 100.0, samples)
        if seen is not None and unseen is not None:
            lines.append(f"{algo_label(c.cell.algo)}: {seen.mean:.1f} % on the seen half, "
                         f"{unseen.mean:.1f} % on the unseen half "
                         f"(gap {seen.mean - unseen.mean:+.1f} points).")  # fmt: skip
    return lines


def _bullets(lines: list[str]) -> str:
    return "\n".join(f"- {ln}" for ln in lines)


def notes(out: Path, name: str) -> list[str]:
    """The hand-written commentary ``out/name`` (kept across regenerations), if there is one."""
    path = out / name
    if not path.exists():
        return []
    return [f"## Notes (hand-written, `{name}`; check them against the numbers above)", "",
            path.read_text().strip(), ""]  # fmt: skip


def write_table_files(out: Path, stem: str, table: Table, label: str) -> str:
    """``<stem>.md`` and ``<stem>.tex`` in ``out``; returns the Markdown."""
    markdown = to_markdown(table)
    (out / f"{stem}.md").write_text(f"### {table.title}\n\n{markdown}\n")
    (out / f"{stem}.tex").write_text(to_latex(table, label))
    return markdown


def header(title: str, ctx: ReportContext, cells: list[CellRuns]) -> list[str]:
    """Title, provenance (command, machine, runs) and the evaluation protocol."""
    p = ctx.profile
    compute = sum(r.train_s for c in cells for r in c.runs) / 60
    timing = f"Training time summed over the runs' last launches: {compute:.1f} min"
    if stacked := sum(r.stacked for c in cells for r in c.runs):
        timing += (f" ({stacked} runs trained seed-stacked, `seeds=[...]`: each counts its "
                   "share of its job's time)")  # fmt: skip
    if ctx.grid_timing is not None:
        t = ctx.grid_timing
        timing += (f"; wall time of the last training step (`{t['command']}`, finished "
                   f"{t['finished']}): {t['wall_s'] / 60:.1f} min")  # fmt: skip
    goals = run_setting(cells, "experiment.final_eval_goals")
    which_goals = (f"the first {goals} of the paper's 500 fixed test goals (seed 3407)"
                   if goals != 500 else "the paper's 500 fixed test goals (seed 3407)")  # fmt: skip
    max_steps = run_setting(cells, "experiment.eval_max_steps")
    missing = [f"{c.cell.task}/{c.cell.algo} seeds {c.missing}" for c in cells if c.missing]
    setup = learner_setup(cells)
    lines = [
        f"# {title}", "",
        f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `{ctx.command}` "
        f"(profile `{p['name']}`), code version `{code_version()}`.", "",
        f"Machine: {machine()}.", "",
        f"Runs: `{display_path(ctx.sweep_dir)}` (experiment `{p['experiment']}`, "
        f"seeds {list(ctx.seeds)}, "
        f"datasets in `{p['data_dir']}` with {p['episodes']:,} episodes each). {timing}.", "",
        f"Evaluation: {which_goals}, deterministic policy, at most {max_steps} steps, raw env "
        f"rewards; failures count {max_steps} steps. {_estimate_text(len(ctx.seeds))}", "",
        *([f"Learner setup (docs/baselines.md): {setup}.", ""] if setup else []),
    ]  # fmt: skip
    if missing:
        lines += ["**Missing runs** (cells marked `missing`): " + "; ".join(missing), ""]
    return lines


def _estimate_text(n_seeds: int) -> str:
    """What the numbers of a report are, for ``n_seeds`` seeds per cell."""
    if n_seeds < 2:
        return "Ours: one seed per cell, so no confidence interval."
    return (
        f"Ours: mean over {n_seeds} seeds and the 95% percentile-bootstrap confidence interval "
        "of that mean (coarse with few seeds: never wider than [min, max] over seeds)."
    )


def write_report(out: Path, ctx: ReportContext, by_task: dict[str, list[CellRuns]],
                 samples: int, trajectory_episodes: int) -> Path:  # fmt: skip
    """``REPORT.md`` and its companions in ``out`` (tables as .md/.tex, CSV, JSON, figures)."""
    out.mkdir(parents=True, exist_ok=True)
    figures = out / "figures"
    all_cells = [c for cells in by_task.values() for c in cells]
    tables = {task: paper_table(task, cells, samples) for task, cells in by_task.items()}
    halves = half_table(by_task["ood"], samples) if "ood" in by_task else None

    lines = header("Reproduction of DiSA-IQL, Tables I and II", ctx, all_cells)
    devs = deviations(ctx.profile, ctx.seeds, all_cells)
    lines += ["## Deviations from the paper's protocol", "",
              _bullets(devs) if devs else "None.", ""]  # fmt: skip
    stems = {"in_dist": "table1_in_dist", "ood": "table2_ood"}
    for task, table in tables.items():
        stem = stems.get(task, f"table_{task}")
        lines += [f"## {table.title}", "", write_table_files(out, stem, table, f"tab:{task}"), "",
                  f"LaTeX: [`{stem}.tex`]({stem}.tex).", "", "Reading:", "",
                  _bullets(reading(task, by_task[task], samples)), ""]  # fmt: skip
    if halves is not None:
        lines += [f"## {halves.title}", "",
                  write_table_files(out, "table2_ood_halves", halves, "tab:ood_halves"), "",
                  "LaTeX: [`table2_ood_halves.tex`](table2_ood_halves.tex).", "",
                  _bullets(half_reading(by_task["ood"], samples)), ""]  # fmt: skip
    paths = {
        "goal regions of both settings": plot_goal_regions(
            figures / "goal_regions.png", list(by_task), n_goals=500),
        "training curves (periodic evaluation on the first test goals)": plot_training_curves(
            figures / "training_curves.png", by_task),
        "trajectories of each algorithm in each setting": plot_trajectories(
            figures / "trajectories.png", by_task, trajectory_episodes),
    }  # fmt: skip
    lines += notes(out, "NOTES.md")
    lines += ["## Figures", ""]
    for caption, path in paths.items():
        lines += [f"### {caption.capitalize()}", "", f"![{caption}]({path.relative_to(out)})", ""]
    lines += ["## Files", "",
              "- `runs.csv`: every run's final metrics (all 500 goals, per half for OOD);",
              "- `tables.json`: every table cell (mean, low, high, n) and the paper's value;",
              "- `*.md`, `*.tex`: each table alone.", ""]  # fmt: skip
    if (out / "ABLATION.md").exists():
        lines += [
            "The penalty ablation (`make ablate-penalties`) is in [ABLATION.md](ABLATION.md).",
            "",
        ]
    write_runs_csv(out / "runs.csv", all_cells)
    payload = {k: table_json(t) for k, t in tables.items()}
    if halves is not None:
        payload["ood_halves"] = table_json(halves)
    write_json(out / "tables.json", payload)
    report = out / "REPORT.md"
    report.write_text("\n".join(lines))
    return report


def write_ablation(out: Path, ctx: ReportContext, cells: list[CellRuns], samples: int,
                   sections: list[str] = ()) -> Path:  # fmt: skip
    """``ABLATION.md``: DiSA-IQL with each penalty on the ablation task (mean, 95% CI), then
    ``sections`` (the penalty-scale study's) and the hand-written notes."""
    out.mkdir(parents=True, exist_ok=True)
    labels = [c.cell.penalty for c in cells]
    metrics = [
        ("success_rate", "success rate (%)", 100.0),
        ("left_success_rate", "seen half (%)", 100.0),
        ("right_success_rate", "unseen half (%)", 100.0),
        ("average_return", "average reward", 1.0),
        ("average_steps", "average steps", 1.0),
    ]
    est: dict[str, list[Estimate | None]] = {
        label: [estimate(c, key, scale, samples) if c.runs and key in c.runs[0].metrics else None
                for c in cells]
        for key, label, scale in metrics
    }  # fmt: skip
    head = "| penalty | " + " | ".join(m[1] for m in metrics) + " |"
    rows = [head, "|---" + "|---:" * len(metrics) + "|"]
    for i, name in enumerate(labels):
        cells_txt = [format_estimate(est[m[1]][i], 1) for m in metrics]
        rows.append(f"| {name} | " + " | ".join(cells_txt) + " |")
    chart = plot_ablation(out / "figures" / "ablation.png", labels,
                          {m[1]: est[m[1]] for m in metrics[:3]}, "success rate (%)",
                          f"DiSA-IQL penalties on {cells[0].cell.task} (mean, 95% CI)")  # fmt: skip
    task = cells[0].cell.task
    lines = header(f"DiSA-IQL penalty ablation on `{task}`", ctx, cells)
    devs = deviations(ctx.profile, ctx.seeds, cells)
    lines += ["## Deviations from the paper's protocol", "",
              _bullets(devs) if devs else "None.", "", "## Results", ""]  # fmt: skip
    best = max((i for i in range(len(cells)) if est[metrics[0][1]][i] is not None),
               key=lambda i: est[metrics[0][1]][i].mean, default=None)  # fmt: skip
    lines += ["Every penalty kind of the registry (`none`: alpha = 0, i.e. IQL through the DiSA "
              "code path), each with its own alpha_0 (its `Config` in `disa_iql/penalties/`).", "",
              "\n".join(rows), ""]  # fmt: skip
    if best is not None:
        b = est[metrics[0][1]][best]
        overlapping = [labels[i] for i, e in enumerate(est[metrics[0][1]])
                       if e is not None and i != best and e.high >= b.low]  # fmt: skip
        others = ", ".join(f"`{x}`" for x in overlapping) or "no other penalty"
        lines += [f"Highest mean success: `{labels[best]}` ({b.mean:.1f} %); its 95% CI overlaps "
                  f"those of {others}.", ""]  # fmt: skip
    lines += [f"![ablation]({chart.relative_to(out)})", "", *sections,
              *notes(out, "ABLATION_NOTES.md")]  # fmt: skip
    write_runs_csv(out / "ablation_runs.csv", cells)
    report = out / "ABLATION.md"
    report.write_text("\n".join(lines))
    return report
