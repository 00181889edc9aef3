"""The penalty ablation: DiSA-IQL with every penalty kind of the registry on one task, and the
penalty-scale study (``scales``): its success against the size of its penalty, per kind,
beside the reference algorithm (IQL).

The count penalty (and its ``log1p`` variant, in the same reward units) runs at
``alpha_0 = s`` for each nominal scale ``s``. A divergence kind (value units) runs at the
``alpha_0`` whose batch-mean penalty at the start of training equals the count penalty's at
``s``: ``alpha_0 = s * mean_P(count) / mean_P(kind)``, the means at ``alpha_0 = 1`` measured by
:mod:`disa_iql.train.calibrate` on the task before training (recorded in the run store's
``calibration/`` and in the report). A point equal to a kind's defaults is the ablation's run.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from disa_iql.algorithms import algo_label
from disa_iql.study import (
    RETURN,
    SEEN,
    STEPS,
    SUCCESS,
    UNSEEN,
    Arm,
    Context,
    Study,
    StudyOptions,
    register_study,
)
from disa_iql.study.launch import StudyError, algo_name, profile_overrides, run_command
from disa_iql.study.records import CellRuns, read_rows
from disa_iql.study.render import bar_figure, md_table, save_figure
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.runner import Cell, subdirs
from disa_iql.study.spec import resolved, verdict
from disa_iql.study.specs.tables import deviations
from disa_iql.train.calibrate import SCALE_KINDS

#: every penalty kind of the registry, `none` (alpha = 0) included
ALL_PENALTIES = ["none", "count", "tv", "kl", "chi2", "wasserstein"]
#: kinds in the reward units of the count penalty: run at alpha_0 = s, not calibrated
UNCALIBRATED = ("count", "count_log1p")
METRICS = (
    SUCCESS,
    replace(SEEN, label="seen half"),
    replace(UNSEEN, label="unseen half"),
    RETURN,
    replace(STEPS, decimals=1),
)
SCALE_METRICS = (replace(SUCCESS, label="success"), replace(UNSEEN, label="unseen half"))


@dataclass
class AblationOptions(StudyOptions):
    tasks: list[str] | None = field(default_factory=lambda: ["ood"])  # the first is used
    algo: str = "disa_iql"  # a penalised algorithm: its penalty is swept
    penalties: list[str] = field(default_factory=lambda: list(ALL_PENALTIES))
    scales: list[float] = field(default_factory=list)  # nominal scales (empty: no scale study)
    scale_penalties: list[str] = field(default_factory=lambda: list(SCALE_KINDS))
    reference: str = "iql"  # the scale study's reference algorithm, drawn as a band


def _value(value: bool | float) -> str:
    """``value`` as Hydra's override grammar reads it (``true``, ``0.3``)."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def point_arm(kind: str, nominal: float, alpha_0: float) -> Arm:
    """The arm of one kind at one nominal scale: its penalty and ``algo.penalty.*``."""
    penalty, fields = SCALE_KINDS[kind]
    sets = {**fields, "alpha_0": alpha_0}
    return Arm(
        f"{kind} {nominal:g}",
        (f"penalty={penalty}", *(f"algo.penalty.{k}={_value(v)}" for k, v in sets.items())),
    )


def scale_points(
    kinds: list[str], scales: list[float], means: dict[str, float]
) -> list[tuple[str, float, float]]:
    """``(kind, nominal, alpha_0)`` of every kind at every scale (``means``: the calibration's
    mean penalty at ``alpha_0 = 1`` per kind, the count penalty's included)."""
    if unknown := sorted(set(kinds) - set(SCALE_KINDS)):
        raise StudyError(
            f"study.scale_penalties: unknown {unknown}; valid: {', '.join(SCALE_KINDS)}"
        )
    factor = {k: 1.0 if k in UNCALIBRATED else means["count"] / means[k] for k in kinds}
    return [(k, s, float(f"{s * factor[k]:.4g}")) for k in kinds for s in scales]


def penalty_course(cell: CellRuns) -> str:
    """``"<first> -> <peak>"``: the logged batch-mean penalty P (alpha_t times the penalty)
    at its first log and at its peak over training, each the median over the runs."""
    firsts, peaks = [], []
    for run in cell.runs:
        if values := [row["penalty"] for row in read_rows(run) if "penalty" in row]:
            firsts.append(values[0])
            peaks.append(max(values))
    return f"{np.median(firsts):.3g} -> {np.median(peaks):.3g}" if firsts else "-"


@register_study
class Ablation(Study):
    name = "ablation"
    title = "DiSA-IQL penalty ablation"
    Options = AblationOptions

    def prepare(self, ctx: Context) -> None:
        """The calibration of the scale study (once per training config, in the store)."""
        o = ctx.options
        ctx.data["points"] = []
        if not o.scales:
            return
        kinds = list(dict.fromkeys(["count", *o.scale_penalties]))
        sub = subdirs(ctx, [Cell(Arm("calibration"), ctx.tasks[0], o.algo)]).popitem()[1]
        found = [p for s in ctx.stores if (p := Path(s) / "calibration" / f"{sub}.json").exists()]
        stale = not found or set(kinds) - set(
            json.loads(found[0].read_text())["mean_penalty_at_alpha_1"]
        )
        if stale and not ctx.report_only:
            found = [Path(ctx.runs_dir) / "calibration" / f"{sub}.json"]
            base = [f"task={ctx.tasks[0]}", "seed=0", *profile_overrides(ctx.profile)]
            run_command(
                [
                    sys.executable,
                    "-m",
                    "disa_iql.train.calibrate",
                    f"--kinds={','.join(kinds)}",
                    f"--out={found[0]}",
                    "--",
                    *base,
                ]
            )
        if not found:
            raise StudyError(
                f"no penalty calibration calibration/{sub}.json in the run stores; "
                "run without report_only"
            )
        ctx.data["calibration"] = json.loads(found[0].read_text())
        means = ctx.data["calibration"]["mean_penalty_at_alpha_1"]
        ctx.data["points"] = scale_points(list(o.scale_penalties), list(o.scales), means)

    def arms(self, ctx: Context) -> list[Arm]:
        o = ctx.options
        arms = [Arm(p, (f"penalty={p}",), algos=(o.algo,)) for p in o.penalties]
        if points := ctx.data["points"]:
            arms += [Arm("reference", algos=(o.reference,))]
            arms += [replace(point_arm(*p), algos=(o.algo,)) for p in points]
        return arms

    def report(self, r: Results) -> list[str]:
        o, task = r.ctx.options, r.ctx.tasks[0]
        algo = algo_name(o.algo)
        cells = [r.cell(p, task, algo) for p in o.penalties]
        rows = [
            [p, *(r.text(c, m) for m in METRICS)] for p, c in zip(o.penalties, cells, strict=True)
        ]
        chart = bar_figure(
            r.out / "figures" / "ablation.png",
            list(o.penalties),
            {m.title: [r.estimate(c, m) for c in cells] for m in METRICS[:3]},
            "success rate (%)",
            f"{algo_label(algo)} penalties on {task} (mean, 95% CI)",
        )
        lines = [
            "## Deviations from the paper's protocol",
            "",
            *([f"- {d}" for d in deviations(r.ctx.profile, r.ctx.seeds, cells)] or ["None."]),
            "",
            f"## Results on `{task}`",
            "",
            "Every penalty kind of the registry (`none`: alpha = 0, i.e. IQL through the "
            "DiSA code path), each with its own alpha_0 (its `Config` in "
            "`disa_iql/penalties/`).",
            "",
            *md_table(["penalty", *(m.title for m in METRICS)], rows),
            "",
        ]
        means = {
            p: e.mean
            for p, c in zip(o.penalties, cells, strict=True)
            if (e := r.estimate(c, SUCCESS))
        }
        if means:
            best = max(means, key=means.get)
            diffs = [
                f"`{p}` {format_estimate(d, 1, signed=True)} ({verdict(d)})"
                for p, c in zip(o.penalties, cells, strict=True)
                if p != best and (d := r.diff(c, cells[o.penalties.index(best)], SUCCESS))
            ]
            lines += [
                f"Highest mean success: `{best}` ({means[best]:.1f} %); the others minus it, "
                f"points: {', '.join(diffs) or 'none'}.",
                "",
            ]
        lines += [f"![ablation]({chart.relative_to(r.out)})", ""]
        return lines + (self.scale_section(r) if r.ctx.data["points"] else [])

    def scale_section(self, r: Results) -> list[str]:
        """The penalty-scale study: calibration, table, reading and figure."""
        o, task, cal = r.ctx.options, r.ctx.tasks[0], r.ctx.data["calibration"]
        algo, ref = algo_name(o.algo), r.cell("reference", task, algo_name(o.reference))
        points = [
            (k, s, a, r.cell(point_arm(k, s, a).label, task, algo))
            for k, s, a in r.ctx.data["points"]
        ]

        def row(c: CellRuns) -> list[str]:
            seeds = f"{len(c.runs)} of {len(c.runs) + len(c.missing)}"
            return [seeds, *(r.text(c, m) for m in SCALE_METRICS), penalty_course(c)]

        label = algo_label(algo_name(o.reference))
        rows = [[f"{label} (reference)", "-", "-", *row(ref)]]
        rows += [[k, f"{s:g}", f"{a:.4g}", *row(c)] for k, s, a, c in points]
        head = [
            "penalty",
            "nominal scale",
            "alpha_0",
            "seeds",
            *(m.title for m in SCALE_METRICS),
            "P: first log -> peak (median)",
        ]
        reading = []
        for kind in dict.fromkeys(k for k, *_ in points):
            diffs = [
                (s, r.diff(c, ref, SUCCESS))
                for k, s, _, c in points
                if k == kind and c.runs and not c.missing
            ]
            if not (diffs := [(s, d) for s, d in diffs if d is not None]):
                continue
            best, d = max(diffs, key=lambda x: x[1].mean)
            above = [f"{s:g}" for s, e in diffs if resolved(e) and e.mean > 0]
            below = [f"{s:g}" for s, e in diffs if resolved(e) and e.mean < 0]
            reading.append(
                f"`{kind}`: best mean at scale {best:g}, {format_estimate(d, 1, signed=True)} "
                f"points from {label}; resolved above {label} at "
                f"{', '.join(above) or 'no scale'}, below at {', '.join(below) or 'no scale'}."
            )
        fig = Figure(figsize=(11, 4))
        for ax, m in zip(fig.subplots(1, 2), SCALE_METRICS, strict=True):
            if (e := r.estimate(ref, m)) is not None:
                ax.axhspan(e.low, e.high, color="0.8", label=f"{label} (95% CI)")
                ax.axhline(e.mean, color="0.4", lw=1)
            for kind in dict.fromkeys(k for k, *_ in points):
                pts = [(s, e) for k, s, _, c in points if k == kind and (e := r.estimate(c, m))]
                if pts:
                    err = np.array([[e.mean - e.low, e.high - e.mean] for _, e in pts]).T
                    ax.errorbar(
                        [s for s, _ in pts],
                        [e.mean for _, e in pts],
                        yerr=err,
                        marker="o",
                        capsize=3,
                        label=kind,
                    )
            ax.set_xscale("log")
            ax.set(
                xlabel="nominal penalty scale (count penalty's alpha_0)",
                ylabel=m.title,
                title=f"{algo_label(algo)} {m.title} vs penalty scale (mean, 95% CI)",
            )
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        figure = save_figure(fig, r.out / "figures" / "penalty_scale.png")
        means = ", ".join(f"{k} {v:.4g}" for k, v in cal["mean_penalty_at_alpha_1"].items())
        return [
            "## Penalty scale",
            "",
            "DiSA-IQL with each penalty kind at nominal scales s: `count` and `count_log1p` at "
            "alpha_0 = s (reward units), each divergence kind at alpha_0 = s * mean P(count) / "
            "mean P(kind), so that its batch-mean penalty at the start of training equals the "
            "count penalty's at alpha_0 = s. Calibration (mean P at alpha_0 = 1 over "
            f"{cal['batches']} batches at step 0, seed-0 networks; "
            f"`python -m disa_iql.train.calibrate`, {cal['wall_s']:.0f} s on "
            f"{cal['machine']}, code `{cal['code_version']}`): {means}. The divergence kinds are "
            "in value units of the freshly initialised V: as V grows in training, their penalty "
            "grows relative to the count penalty's. The last column shows it: the logged "
            "batch-mean P = alpha_t x penalty at the first log (step `experiment.log_interval`) "
            "and at its peak over training.",
            "",
            *md_table(head, rows),
            "",
            "Reading:",
            "",
            *(f"- {x}" for x in reading),
            "",
            f"![penalty scale]({figure.relative_to(r.out)})",
            "",
        ]
