"""bf16 against fp32 on results (issue 14): the grid trained with ``experiment.precision=bf16``
beside the same grid in fp32, each cell's success with its 95% CI, bf16 - fp32 with its CI,
the training rates, and how the bf16 runs' GEMMs ran (``bf16_gemms`` of their results). bf16
may become a default only where every CI includes 0."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from disa_iql.algorithms import algo_label
from disa_iql.study import SUCCESS, UNSEEN, Arm, Study, StudyOptions, register_study
from disa_iql.study.render import md_table
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.spec import resolved

METRICS = (replace(SUCCESS, label="success"), replace(UNSEEN, label="unseen half"))


@dataclass
class PrecisionOptions(StudyOptions):
    tasks: list[str] | None = field(default_factory=lambda: ["in_dist", "ood"])
    algos: list[str] | None = field(default_factory=lambda: ["bc", "iql", "disa_iql"])
    seeds: list[int] | None = field(default_factory=lambda: [0, 1, 2])


def steps_per_second(runs: list) -> str:
    rates = [r.config["experiment"]["steps"] / r.train_s for r in runs if r.train_s > 0]
    return f"{np.mean(rates):.0f}" if rates else "nan"


@register_study
class Precision(Study):
    name = "precision"
    title = "bf16 against fp32 on results (issue 14)"
    Options = PrecisionOptions

    def arms(self, ctx) -> list[Arm]:
        return [Arm("fp32"), Arm("bf16", ("experiment.precision=bf16",))]

    def report(self, r: Results) -> list[str]:
        rows, reading, changed, compared = [], [], [], 0
        bf16_runs = [run for c in r.of(arm="bf16") for run in c.runs]
        gemms = Counter(
            json.loads((run.path / "results.json").read_text()).get("bf16_gemms", "not recorded")
            for run in bf16_runs
        )
        for a in r.of(arm="fp32"):
            b = r.cell("bf16", a.task, a.algo)
            if not a.runs or not b.runs:
                continue
            speed = f"{steps_per_second(a.runs)} / {steps_per_second(b.runs)}"
            partial = bool(a.missing or b.missing)
            if partial:  # a partial cell is in the table, not in the verdict
                reading.append(
                    f"{a.task} {algo_label(a.algo)}: not compared (fp32 {len(a.runs)}, "
                    f"bf16 {len(b.runs)} of {len(a.runs) + len(a.missing)} finished runs)"
                )
            for m in METRICS:
                if not r.values(a, m).size:
                    continue
                diff = r.diff(b, a, m)
                rows.append(
                    [
                        a.task,
                        algo_label(a.algo),
                        m.label,
                        r.text(a, m),
                        r.text(b, m),
                        format_estimate(diff, 1, signed=True),
                        f"{len(a.runs)} / {len(b.runs)}",
                        speed,
                    ]
                )
                if not partial and r.values(b, m).size:
                    compared += 1
                    if resolved(diff):
                        changed.append(
                            f"{a.task} {algo_label(a.algo)} {m.label} ({diff.mean:+.1f})"
                        )
        if changed:
            reading.append(
                f"**bf16 changes the result** (CI of bf16 - fp32 excludes 0): "
                f"{'; '.join(changed)}. bf16 does not become a default there."
            )
        elif compared:
            reading.append(
                f"In all {compared} compared metrics the CI of bf16 - fp32 includes "
                "0: no change of the result by bf16 is resolved."
            )
        head = [
            "task",
            "algo",
            "metric",
            "fp32 [95% CI]",
            "bf16 [95% CI]",
            "bf16 - fp32 [95% CI]",
            "seeds fp32 / bf16",
            "steps/s fp32 / bf16",
        ]
        how = ", ".join(f"{n} runs {path}" for path, n in sorted(gemms.items())) or "no runs"
        return [
            "## bf16 - fp32",
            "",
            f"The bf16 runs' GEMMs: {how}. The difference is bf16 - fp32 in points; steps/s "
            "is each run's recorded training rate, on the machine it ran on.",
            "",
            *md_table(head, rows, left=3),
            "",
            "Reading (generated):",
            "",
            *(f"- {x}" for x in reading),
            "",
        ]
