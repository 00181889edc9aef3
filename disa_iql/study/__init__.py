"""The study engine: every report is a short spec (:class:`Study`) over one runner
(:mod:`disa_iql.study.runner`) and one renderer (:mod:`disa_iql.study.render`).

A study names its arms (training overrides), its grid (tasks x algorithms x seeds), its
metrics and contrasts; the engine trains the missing runs into a content-addressed store,
reads them back and writes ``<results_dir>/<study>/{REPORT.md, runs.jsonl, figures/}`` with
the hand-written ``NOTES.md`` appended. ``docs/studies.md`` writes one from a plugin package.
"""

from disa_iql.study.base import Study
from disa_iql.study.registry import STUDIES, register_study
from disa_iql.study.spec import (
    RETURN,
    SEEN,
    STEPS,
    SUCCESS,
    UNSEEN,
    Arm,
    Context,
    Contrast,
    Metric,
    StudyOptions,
    verdict,
)

__all__ = [
    "RETURN",
    "SEEN",
    "STEPS",
    "STUDIES",
    "SUCCESS",
    "UNSEEN",
    "Arm",
    "Context",
    "Contrast",
    "Metric",
    "Study",
    "StudyOptions",
    "register_study",
    "verdict",
]
