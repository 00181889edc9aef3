"""The baseline ablation (``what=baselines``): which policy head and preprocessing make BC and
IQL as strong as the best public implementations, and why.

Each *variant* is the project's defaults with a few training overrides; each runs on every
task and ``profile.baseline_seeds`` as one Hydra multirun of the training app, in
``<sweep dir>/baselines/<variant slug>/`` (the defaults' runs are the tables' own, in the sweep
dir itself, so they are shared with ``make reproduce-tables`` and ``make crosscheck``).

One factor at a time around the defaults, plus the DiSA-IQL authors' reward/time-limit pair.
BC reads neither rewards nor time limits, so its variants are head and observation only.
Diagnostics of the IQL actor (mean over the last quarter of the logged steps): ``weight_ess``
(effective sample size of the advantage weights exp(beta A), fraction of the batch),
``weight_clipped`` (fraction at the clip, 100), ``value_mean`` (V(s)).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from disa_iql.reproduce.collect import Cell, CellRuns, collect
from disa_iql.reproduce.figures import plot_ablation
from disa_iql.reproduce.stats import Estimate, bootstrap_ci, bootstrap_diff
from disa_iql.reproduce.tables import format_estimate

DIAGNOSTICS = ("weight_ess", "weight_clipped", "value_mean")


@dataclass(frozen=True)
class Variant:
    """A row of the ablation: ``label`` and the training overrides from the defaults."""

    label: str
    overrides: tuple[str, ...] = ()
    tasks: tuple[str, ...] | None = None  # ``None``: every task of the profile
    compare_to: str = "defaults"  # label of the row it differs from by one factor

    def run_tasks(self, tasks: list[str]) -> list[str]:
        """The profile's ``tasks`` this variant runs on."""
        return [t for t in tasks if self.tasks is None or t in self.tasks]

    @property
    def slug(self) -> str:
        """Directory name: ``policy_head-tanh_normal__observation-raw`` (``""``: defaults)."""
        parts = [o.split(".", 1)[-1].replace("=", "-") for o in self.overrides]
        return "__".join(parts)


DEFAULTS = Variant("defaults")
#: variants run on ``ood`` only, for CPU time (the task where the choices differ most; on
#: ``in_dist`` every configuration measured is within a few points)
_OOD_ONLY = ("ood",)
#: the study's first base (observations standardised as d3rlpy and CORL do): its rows were
#: measured before raw observations became the default, and are kept as measured
_STD = ("preprocess.observation=standardize",)

#: algorithm -> its variants, the defaults first (``docs/baselines.md`` explains the choice):
#: one factor at a time around the defaults, then the same factors around the standardised
#: base. The project's previous defaults (tanh_normal, raw observations, min-max rewards) are
#: the committed ``results/REPORT.md`` of before this study, on the same dataset files.
VARIANTS: dict[str, list[Variant]] = {
    "bc": [
        DEFAULTS,
        Variant("head tanh_normal", ("algo.policy_head=tanh_normal",)),
        Variant("head gaussian_tanh_mean", ("algo.policy_head=gaussian_tanh_mean",)),
        Variant("observation standardize", _STD),
        Variant("standardize, head tanh_normal", (*_STD, "algo.policy_head=tanh_normal"),
                compare_to="observation standardize"),
    ],
    "iql": [
        DEFAULTS,
        Variant("head tanh_normal", ("algo.policy_head=tanh_normal",)),
        Variant("reward minmax", ("preprocess.reward=minmax",)),
        Variant("head deterministic", ("algo.policy_head=deterministic",)),
        Variant("reward authors", ("preprocess.reward=authors",), _OOD_ONLY),
        Variant("reward authors, time limit terminal",
                ("preprocess.reward=authors", "preprocess.time_limit=terminal"), _OOD_ONLY),
        Variant("time limit terminal", ("preprocess.time_limit=terminal",), _OOD_ONLY),
        Variant("reward raw", ("preprocess.reward=raw",), _OOD_ONLY),
        Variant("observation standardize", _STD),
        Variant("standardize, head tanh_normal", (*_STD, "algo.policy_head=tanh_normal"),
                compare_to="observation standardize"),
        Variant("standardize, reward minmax", (*_STD, "preprocess.reward=minmax"),
                compare_to="observation standardize"),
        Variant("standardize, reward authors", (*_STD, "preprocess.reward=authors"), _OOD_ONLY,
                compare_to="observation standardize"),
    ],
}  # fmt: skip


def variant_sweep_dir(sweep: Path, variant: Variant) -> Path:
    """Where a variant's runs live: the grid's own sweep dir for the defaults."""
    return sweep if not variant.overrides else sweep / "baselines" / variant.slug


@dataclass
class VariantRuns:
    """The finished runs of one variant of one algorithm, per task."""

    algo: str
    variant: Variant
    by_task: dict[str, CellRuns]


def collect_variants(sweep: Path, tasks: list[str], seeds: list[int],
                     penalty: str) -> list[VariantRuns]:  # fmt: skip
    """Every variant's finished runs (unfinished seeds listed as missing)."""
    out = []
    for algo, variants in VARIANTS.items():
        for v in variants:
            cells = [Cell(t, algo, penalty) for t in v.run_tasks(tasks)]
            found = collect(variant_sweep_dir(sweep, v), cells, seeds)
            out.append(VariantRuns(algo, v, {c.task: runs for c, runs in found.items()}))
    return out


def diagnostics(run_dir: Path, tail: float = 0.25) -> dict[str, float]:
    """Mean of each :data:`DIAGNOSTICS` key over the last ``tail`` of the logged loss rows."""
    path = run_dir / "metrics.json"
    rows = json.loads(path.read_text()) if path.exists() else []
    rows = [r for r in rows if "weight_ess" in r]
    rows = rows[int(len(rows) * (1 - tail)) :]
    return {k: float(np.mean([r[k] for r in rows])) for k in DIAGNOSTICS} if rows else {}


#: (column label, task, metric key, scale)
COLUMNS = (
    ("in_dist success (%)", "in_dist", "success_rate", 100.0),
    ("ood success (%)", "ood", "success_rate", 100.0),
    ("ood unseen half (%)", "ood", "right_success_rate", 100.0),
    ("ood seen half (%)", "ood", "left_success_rate", 100.0),
    ("ood return", "ood", "average_return", 1.0),
    ("ood steps", "ood", "average_steps", 1.0),
)


def _format(runs: CellRuns | None, key: str, scale: float, samples: int) -> str:
    if runs is None:
        return "not run"
    return format_estimate(_estimate(_values(runs, key, scale), samples), 1)


def _values(runs: CellRuns | None, key: str, scale: float) -> np.ndarray:
    if runs is None or not runs.runs or key not in runs.runs[0].metrics:
        return np.array([])
    return runs.values(key) * scale


def _estimate(values: np.ndarray, samples: int) -> Estimate | None:
    return bootstrap_ci(values, samples=samples) if values.size else None


def _diag_cell(vr: VariantRuns, task: str, key: str) -> str:
    runs = vr.by_task.get(task)
    values = [diagnostics(r.path).get(key) for r in (runs.runs if runs else [])]
    values = [v for v in values if v is not None]
    return f"{np.mean(values):.3g}" if values else ""


def variant_table(rows: list[VariantRuns], samples: int) -> list[str]:
    """Markdown: one row per variant, mean [95% CI] per column, then the IQL diagnostics."""
    algo = rows[0].algo
    diag = algo != "bc"
    head = ["variant", *(c[0] for c in COLUMNS)]
    if diag:
        head += ["ESS in/ood", "clipped in/ood", "V(s) ood"]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for vr in rows:
        cells = [_format(vr.by_task.get(t), k, s, samples) for _, t, k, s in COLUMNS]
        if diag:
            pair = [" / ".join(_diag_cell(vr, t, k) for t in ("in_dist", "ood"))
                    for k in ("weight_ess", "weight_clipped")]  # fmt: skip
            cells += [*pair, _diag_cell(vr, "ood", "value_mean")]
        lines.append(f"| {vr.variant.label} | " + " | ".join(cells) + " |")
    return lines


def reading(rows: list[VariantRuns], samples: int) -> list[str]:
    """Each variant's change of success against the row it differs from by one factor
    (``Variant.compare_to``, the defaults unless stated), with the 95% CI of the difference,
    per task and on the OOD unseen half; generated from the numbers."""
    by_label = {vr.variant.label: vr for vr in rows}
    out = []
    for vr in rows[1:]:
        default = by_label[vr.variant.compare_to]
        parts = []
        for label, task, key in (("in_dist", "in_dist", "success_rate"),
                                 ("ood", "ood", "success_rate"),
                                 ("ood unseen half", "ood", "right_success_rate")):  # fmt: skip
            a = _values(vr.by_task.get(task), key, 100.0)
            b = _values(default.by_task.get(task), key, 100.0)
            if not (a.size and b.size):
                continue
            d = bootstrap_diff(a, b, samples=samples)
            if min(a.size, b.size) < 2:
                verdict = "one seed on a side: no CI"
            else:
                verdict = "CI excludes 0" if d.low > 0 or d.high < 0 else "CI includes 0"
            parts.append(f"{label} {d.mean:+.1f} points [{d.low:+.1f}, {d.high:+.1f}] "
                         f"({verdict})")  # fmt: skip
        if parts:
            out.append(f"`{vr.variant.label}` vs {vr.variant.compare_to}: "
                       + "; ".join(parts) + ".")  # fmt: skip
    return out


def write_runs_csv(path: Path, rows: list[VariantRuns]) -> Path:
    """One line per finished run: algo, variant, task, seed, final metrics, diagnostics."""
    keys = ["success_rate", "left_success_rate", "right_success_rate", "average_return",
            "average_steps"]  # fmt: skip
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["algo", "variant", "overrides", "task", "seed", *keys, *DIAGNOSTICS])
        for vr in rows:
            for task, runs in vr.by_task.items():
                for r in runs.runs:
                    diag = diagnostics(r.path)
                    writer.writerow([vr.algo, vr.variant.label, " ".join(vr.variant.overrides),
                                     task, r.seed, *(r.metrics.get(k, "") for k in keys),
                                     *(diag.get(k, "") for k in DIAGNOSTICS)])  # fmt: skip
    return path


def plot(path: Path, rows: list[VariantRuns], samples: int) -> Path:
    """Grouped bars per variant: in_dist, ood and ood-unseen success (mean, 95% CI)."""
    groups = {
        label: [_estimate(_values(vr.by_task.get(t), k, s), samples) for vr in rows]
        for label, t, k, s in COLUMNS[:3]
    }
    labels = [vr.variant.label.replace(", ", ",\n").replace(" (", "\n(") for vr in rows]
    title = f"{rows[0].algo.upper()}: policy head and preprocessing (mean, 95% CI)"
    return plot_ablation(path, labels, groups, "success rate (%)", title)


def write_baselines(out: Path, header: list[str], found: list[VariantRuns], samples: int,
                    notes: list[str]) -> Path:  # fmt: skip
    """``BASELINES.md`` (a table, a reading and a figure per algorithm) and
    ``baselines_runs.csv`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        *header, "## Variants", "",
        "Each row is the defaults (first row) with the listed change; a `standardize, ...` row "
        "changes one more factor of the `observation standardize` row, and its reading "
        "compares the two. ESS: effective sample "
        "size of the IQL actor's advantage "
        "weights as a fraction of the batch; clipped: fraction of weights at 100; V(s): mean "
        "state value (training units); means over the last quarter of training.", "",
    ]  # fmt: skip
    for algo in VARIANTS:
        rows = [vr for vr in found if vr.algo == algo]
        figure = plot(out / "figures" / f"baselines_{algo}.png", rows, samples)
        lines += [f"## {algo.upper()}", "", *variant_table(rows, samples), "", "Reading:", "",
                  *(f"- {x}" for x in reading(rows, samples)), "",
                  f"![{algo} variants]({figure.relative_to(out)})", ""]  # fmt: skip
    lines += notes
    write_runs_csv(out / "baselines_runs.csv", found)
    report = out / "BASELINES.md"
    report.write_text("\n".join(lines))
    return report
