"""The baseline ablation: which policy head and preprocessing make BC and IQL as strong as the
best public implementations, and why (``docs/baselines.md``).

Each *variant* is the project's defaults with a few training overrides, one factor at a time
around the defaults, plus the DiSA-IQL authors' reward / time-limit pair; BC reads neither
rewards nor time limits, so its variants are head and observation only. Diagnostics of the
IQL actor (mean over the last quarter of the logged steps): ``weight_ess`` (effective sample
size of the advantage weights exp(beta A), fraction of the batch), ``weight_clipped``
(fraction at the clip, 100), ``value_mean`` (V(s)).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from disa_iql.study import (
    RETURN,
    SEEN,
    STEPS,
    SUCCESS,
    UNSEEN,
    Arm,
    Study,
    StudyOptions,
    register_study,
)
from disa_iql.study.records import CellRuns, read_rows
from disa_iql.study.render import bar_figure, md_table
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.spec import verdict

DIAGNOSTICS = ("weight_ess", "weight_clipped", "value_mean")
#: the study's first base (observations standardised as d3rlpy and CORL do): its rows were
#: measured before raw observations became the default, and are kept as measured
STD = ("preprocess.observation=standardize",)
OOD = ("ood",)  # variants run on ood only, for CPU time (in_dist: all within a few points)
#: algorithm -> (label, overrides, tasks or None, the row it differs from by one factor)
VARIANTS: dict[str, list[tuple[str, tuple[str, ...], tuple[str, ...] | None, str]]] = {
    "bc": [
        ("defaults", (), None, ""),
        ("head tanh_normal", ("algo.policy_head=tanh_normal",), None, "defaults"),
        ("head gaussian_tanh_mean", ("algo.policy_head=gaussian_tanh_mean",), None, "defaults"),
        ("observation standardize", STD, None, "defaults"),
        (
            "standardize, head tanh_normal",
            (*STD, "algo.policy_head=tanh_normal"),
            None,
            "observation standardize",
        ),
    ],
    "iql": [
        ("defaults", (), None, ""),
        ("head tanh_normal", ("algo.policy_head=tanh_normal",), None, "defaults"),
        ("reward minmax", ("preprocess.reward=minmax",), None, "defaults"),
        ("head deterministic", ("algo.policy_head=deterministic",), None, "defaults"),
        ("reward authors", ("preprocess.reward=authors",), OOD, "defaults"),
        (
            "reward authors, time limit terminal",
            ("preprocess.reward=authors", "preprocess.time_limit=terminal"),
            OOD,
            "defaults",
        ),
        ("time limit terminal", ("preprocess.time_limit=terminal",), OOD, "defaults"),
        ("reward raw", ("preprocess.reward=raw",), OOD, "defaults"),
        ("observation standardize", STD, None, "defaults"),
        (
            "standardize, head tanh_normal",
            (*STD, "algo.policy_head=tanh_normal"),
            None,
            "observation standardize",
        ),
        (
            "standardize, reward minmax",
            (*STD, "preprocess.reward=minmax"),
            None,
            "observation standardize",
        ),
        (
            "standardize, reward authors",
            (*STD, "preprocess.reward=authors"),
            OOD,
            "observation standardize",
        ),
    ],
}
#: (column label, task, metric)
COLUMNS = (
    ("in_dist success (%)", "in_dist", SUCCESS),
    ("ood success (%)", "ood", SUCCESS),
    ("ood unseen half (%)", "ood", UNSEEN),
    ("ood seen half (%)", "ood", SEEN),
    ("ood return", "ood", RETURN),
    ("ood steps", "ood", replace(STEPS, decimals=1)),
)


@dataclass
class BaselinesOptions(StudyOptions):
    seeds: list[int] | None = field(default_factory=lambda: [0, 1])


def diagnostics(cell: CellRuns | None, key: str, tail: float = 0.25) -> str:
    """Mean over the cell's runs of ``key``'s mean over the last ``tail`` of the logged rows."""
    values = []
    for run in cell.runs if cell else []:
        rows = [r for r in read_rows(run) if "weight_ess" in r]
        if rows := rows[int(len(rows) * (1 - tail)) :]:
            values.append(float(np.mean([r[key] for r in rows])))
    return f"{np.mean(values):.3g}" if values else ""


@register_study
class Baselines(Study):
    name = "baselines"
    title = "Baselines: policy head and preprocessing of BC and IQL"
    Options = BaselinesOptions

    def arms(self, ctx) -> list[Arm]:
        return [
            Arm(label, overrides, tasks, (algo,))
            for algo, variants in VARIANTS.items()
            for label, overrides, tasks, _ in variants
        ]

    def report(self, r: Results) -> list[str]:
        lines = [
            "## Variants",
            "",
            "Each row is the defaults (first row) with the listed change; a `standardize, "
            "...` row changes one more factor of the `observation standardize` row, and its "
            "reading compares the two. ESS: effective sample size of the IQL actor's "
            "advantage weights as a fraction of the batch; clipped: fraction of weights at "
            "100; V(s): mean state value (training units); means over the last quarter of "
            "training.",
            "",
        ]
        for algo, variants in VARIANTS.items():
            head, rows, reading = ["variant", *(c[0] for c in COLUMNS)], [], []
            if algo != "bc":
                head += ["ESS in/ood", "clipped in/ood", "V(s) ood"]
            for label, _, _, base in variants:
                cells = [r.text(r.cell(label, t, algo), m) for _, t, m in COLUMNS]
                if algo != "bc":
                    cells += [
                        " / ".join(
                            diagnostics(r.cell(label, t, algo), k) for t in ("in_dist", "ood")
                        )
                        for k in DIAGNOSTICS[:2]
                    ] + [diagnostics(r.cell(label, "ood", algo), "value_mean")]
                rows.append([label, *cells])
                parts = []
                for what, task, m in (
                    ("in_dist", "in_dist", SUCCESS),
                    ("ood", "ood", SUCCESS),
                    ("ood unseen half", "ood", UNSEEN),
                ):
                    if base and (
                        d := r.diff(r.cell(label, task, algo), r.cell(base, task, algo), m)
                    ):
                        parts.append(
                            f"{what} {format_estimate(d, 1, signed=True)} points ({verdict(d)})"
                        )
                if parts:
                    reading.append(f"`{label}` vs {base}: " + "; ".join(parts) + ".")
            groups = {
                c[0]: [r.estimate(r.cell(v[0], c[1], algo), c[2]) for v in variants]
                for c in COLUMNS[:3]
            }
            names = [v[0].replace(", ", ",\n") for v in variants]
            png = bar_figure(
                r.out / "figures" / f"baselines_{algo}.png",
                names,
                groups,
                "success rate (%)",
                f"{algo.upper()}: policy head and preprocessing (mean, 95% CI)",
            )
            lines += [
                f"## {algo.upper()}",
                "",
                *md_table(head, rows),
                "",
                "Reading:",
                "",
                *(f"- {x}" for x in reading),
                "",
                f"![{algo} variants]({png.relative_to(r.out)})",
                "",
            ]
        return lines
