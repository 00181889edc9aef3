"""The penalty-scale study (``what=ablation`` with ``profile.ablation_scales``): DiSA-IQL's
success against the size of its penalty, per penalty kind, beside IQL.

The count penalty (and its ``log1p`` variant, in the same reward units) runs at
``alpha_0 = s`` for each nominal scale ``s``. A divergence kind (value units) runs at the
``alpha_0`` whose batch-mean penalty at the start of training equals the count penalty's at
``s``: ``alpha_0 = s * mean_P(count) / mean_P(kind)``, the means at ``alpha_0 = 1`` measured by
:mod:`disa_iql.train.calibrate` on the ablation task (recorded in
``<sweep dir>/penalty_scale/calibration.json`` and in the report). Each point trains
``profile.ablation_seeds`` in ``<sweep dir>/penalty_scale/<kind>-<s>/``; a point equal to a
kind's defaults is the penalty ablation's own run.
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from disa_iql.penalties import PENALTY_REGISTRY
from disa_iql.reproduce.collect import Cell, CellRuns, collect
from disa_iql.reproduce.figures import save_figure
from disa_iql.reproduce.stats import Estimate, bootstrap_ci, bootstrap_diff
from disa_iql.reproduce.tables import format_estimate
from disa_iql.train.calibrate import SCALE_KINDS

#: kinds in the reward units of the count penalty: run at alpha_0 = s, not calibrated
UNCALIBRATED = ("count", "count_log1p")


@dataclass(frozen=True)
class ScalePoint:
    """One kind at one nominal scale, and the ``alpha_0`` it runs with."""

    kind: str  # a label of SCALE_KINDS
    nominal: float
    alpha_0: float

    @property
    def penalty(self) -> str:
        return SCALE_KINDS[self.kind][0]

    def overrides(self) -> tuple[str, ...]:
        """The ``algo.penalty.*`` overrides of this point (``penalty=`` is :attr:`penalty`)."""
        fields = {**SCALE_KINDS[self.kind][1], "alpha_0": self.alpha_0}
        return tuple(f"algo.penalty.{k}={_override_value(v)}" for k, v in fields.items())

    def is_default(self) -> bool:
        """Whether this point is its penalty's default config (the ablation's own run)."""
        penalty, fields = SCALE_KINDS[self.kind]
        return not fields and self.alpha_0 == PENALTY_REGISTRY[penalty].Config().alpha_0

    def sweep_dir(self, sweep: Path) -> Path:
        if self.is_default():
            return sweep
        return sweep / "penalty_scale" / f"{self.kind}-{self.nominal:g}"


def _override_value(value: bool | float) -> str:
    """``value`` as Hydra's override grammar reads it (``true``, ``0.3``)."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def calibration_command(overrides: list[str], kinds: list[str], out: Path) -> list[str]:
    """The :mod:`disa_iql.train.calibrate` call writing ``out`` for ``kinds``."""
    return [sys.executable, "-m", "disa_iql.train.calibrate", f"--kinds={','.join(kinds)}",
            f"--out={out}", "--", *overrides]  # fmt: skip


def scale_points(
    kinds: list[str], scales: list[float], means: dict[str, float]
) -> list[ScalePoint]:
    """Every kind at every nominal scale with its calibrated ``alpha_0`` (``means``: mean
    penalty at ``alpha_0 = 1`` per kind, the count penalty's included)."""
    unknown = sorted(set(kinds) - set(SCALE_KINDS))
    if unknown:
        raise ValueError(f"profile.scale_penalties: unknown {unknown}; valid: "
                         f"{', '.join(SCALE_KINDS)}")  # fmt: skip
    points = []
    for kind in kinds:
        factor = 1.0 if kind in UNCALIBRATED else means["count"] / means[kind]
        points += [ScalePoint(kind, s, float(f"{s * factor:.4g}")) for s in scales]
    return points


def read_calibration(path: Path) -> dict[str, float]:
    return json.loads(path.read_text())["mean_penalty_at_alpha_1"]


@dataclass
class PointRuns:
    point: ScalePoint
    runs: CellRuns


def collect_points(sweep: Path, points: list[ScalePoint], task: str, algo: str,
                   seeds: list[int]) -> list[PointRuns]:  # fmt: skip
    out = []
    for p in points:
        cell = Cell(task, algo, p.penalty)
        out.append(PointRuns(p, collect(p.sweep_dir(sweep), [cell], seeds)[cell]))
    return out


def _estimate(runs: CellRuns, key: str, samples: int) -> Estimate | None:
    if not runs.runs or key not in runs.runs[0].metrics:
        return None
    return bootstrap_ci(runs.values(key) * 100.0, samples=samples)


#: (label, metric key)
METRICS = (("success (%)", "success_rate"), ("unseen half (%)", "right_success_rate"))


def penalty_course(runs: CellRuns) -> str:
    """``"<first> -> <peak>"``: the logged batch-mean penalty P (alpha_t times the penalty,
    the ``penalty`` column of each run's ``metrics.json``) at its first log and at its peak
    over training, each the median over the runs; ``"-"`` where none is logged."""
    firsts, peaks = [], []
    for run in runs.runs:
        path = run.path / "metrics.json"
        rows = json.loads(path.read_text()) if path.exists() else []
        if values := [row["penalty"] for row in rows if "penalty" in row]:
            firsts.append(values[0])
            peaks.append(max(values))
    return f"{np.median(firsts):.3g} -> {np.median(peaks):.3g}" if firsts else "-"


def scale_table(found: list[PointRuns], reference: CellRuns, ref_label: str,
                samples: int) -> list[str]:  # fmt: skip
    """Markdown: kind, nominal scale, alpha_0, seeds finished, success and unseen-half
    success (95% CI), and the course of the batch-mean penalty (:func:`penalty_course`)."""
    head = ["penalty", "nominal scale", "alpha_0", "seeds", *(m[0] for m in METRICS),
            "P: first log -> peak (median)"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |",
             "|---|---:|---:|---:" + "|---:" * len(METRICS) + "|---:|"]  # fmt: skip

    def row(runs: CellRuns) -> str:
        seeds = f"{len(runs.runs)} of {len(runs.runs) + len(runs.missing)}"
        cells = [format_estimate(_estimate(runs, key, samples), 1) for _, key in METRICS]
        return " | ".join([seeds, *cells, penalty_course(runs)])

    lines.append(f"| {ref_label} (reference) | - | - | {row(reference)} |")
    for pr in found:
        p = pr.point
        lines.append(f"| {p.kind} | {p.nominal:g} | {p.alpha_0:.4g} | {row(pr.runs)} |")
    return lines


def reading(found: list[PointRuns], reference: CellRuns, ref_label: str,
            samples: int) -> list[str]:  # fmt: skip
    """Per kind: its best scale, and the scales whose difference from the reference (95%
    bootstrap CI of the difference of means) lies above or below 0 (generated), over the
    points whose every seed finished (partial points are in the table only)."""
    if not reference.runs:
        return []
    ref = reference.values("success_rate") * 100.0
    out = []
    for kind in dict.fromkeys(pr.point.kind for pr in found):
        rows = [(pr.point, pr.runs.values("success_rate") * 100.0) for pr in found
                if pr.point.kind == kind and pr.runs.runs and not pr.runs.missing]  # fmt: skip
        if not rows:
            continue
        diffs = [(p, bootstrap_diff(v, ref, samples=samples)) for p, v in rows]
        best, d = max(diffs, key=lambda r: r[1].mean)
        above = [f"{p.nominal:g}" for p, e in diffs if e.n >= 2 and e.low > 0]
        below = [f"{p.nominal:g}" for p, e in diffs if e.n >= 2 and e.high < 0]
        out.append(
            f"`{kind}`: best mean at scale {best.nominal:g}, {d.mean:+.1f} [{d.low:+.1f}, "
            f"{d.high:+.1f}] points from {ref_label}; resolved above {ref_label} at "
            f"{', '.join(above) or 'no scale'}, below at {', '.join(below) or 'no scale'}."
        )
    return out


def plot(path: Path, found: list[PointRuns], reference: CellRuns, ref_label: str,
         samples: int) -> Path:  # fmt: skip
    """Success and unseen-half success against the nominal scale (log axis), one line per
    kind, the reference algorithm's 95% CI as a horizontal band."""
    fig = Figure(figsize=(11, 4))
    axes = fig.subplots(1, 2, sharey=False)
    for ax, (label, key) in zip(axes, METRICS, strict=True):
        ref = _estimate(reference, key, samples)
        if ref is not None:
            ax.axhspan(ref.low, ref.high, color="0.8", label=f"{ref_label} (95% CI)")
            ax.axhline(ref.mean, color="0.4", lw=1)
        for kind in dict.fromkeys(pr.point.kind for pr in found):
            pts = [(pr.point.nominal, e) for pr in found if pr.point.kind == kind
                   if (e := _estimate(pr.runs, key, samples)) is not None]  # fmt: skip
            if not pts:
                continue
            x = np.array([p[0] for p in pts])
            mean = np.array([e.mean for _, e in pts])
            err = np.array([[e.mean - e.low, e.high - e.mean] for _, e in pts]).T
            ax.errorbar(x, mean, yerr=err, marker="o", capsize=3, label=kind)
        ax.set_xscale("log")
        ax.set(xlabel="nominal penalty scale (count penalty's alpha_0)", ylabel=label,
               title=f"DiSA-IQL {label} vs penalty scale (mean, 95% CI)")  # fmt: skip
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    return save_figure(fig, path)


def write_runs_csv(path: Path, found: list[PointRuns]) -> Path:
    keys = ["success_rate", "left_success_rate", "right_success_rate", "average_return",
            "average_steps"]  # fmt: skip
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["kind", "nominal", "alpha_0", "seed", *keys])
        for pr in found:
            for r in pr.runs.runs:
                writer.writerow([pr.point.kind, pr.point.nominal, pr.point.alpha_0, r.seed,
                                 *(r.metrics.get(k, "") for k in keys)])  # fmt: skip
    return path


def section(out: Path, found: list[PointRuns], reference: CellRuns, ref_label: str,
            calibration: dict, samples: int) -> list[str]:  # fmt: skip
    """The ``## Penalty scale`` section of ``ABLATION.md`` (figure and CSV written to ``out``)."""
    figure = plot(out / "figures" / "penalty_scale.png", found, reference, ref_label, samples)
    write_runs_csv(out / "penalty_scale_runs.csv", found)
    means = calibration["mean_penalty_at_alpha_1"]
    cal = ", ".join(f"{k} {v:.4g}" for k, v in means.items())
    return [
        "## Penalty scale", "",
        "DiSA-IQL with each penalty kind at nominal scales s: `count` and `count_log1p` at "
        "alpha_0 = s (reward units), each divergence kind at alpha_0 = s * mean P(count) / "
        "mean P(kind), so that its batch-mean penalty at the start of training equals the "
        "count penalty's at alpha_0 = s. Calibration (mean P at alpha_0 = 1 over "
        f"{calibration['batches']} batches at step 0, seed-0 networks; "
        f"`python -m disa_iql.train.calibrate`, {calibration['wall_s']:.0f} s on "
        f"{calibration['machine']}, code `{calibration['code_version']}`): {cal}. The "
        "divergence kinds are in value units of the freshly initialised V: as V grows in "
        "training, their penalty grows relative to the count penalty's. The last column "
        "shows it: the logged batch-mean P = alpha_t x penalty at the first log (step "
        "`experiment.log_interval`) and at its peak over training.", "",
        *scale_table(found, reference, ref_label, samples), "", "Reading:", "",
        *(f"- {x}" for x in reading(found, reference, ref_label, samples)), "",
        f"![penalty scale]({figure.relative_to(out)})", "",
    ]  # fmt: skip
