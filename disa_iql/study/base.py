"""A study's spec: what it trains (its arms over the grid) and what its report says, with hooks
for what is special. A spec subclasses :class:`Study` and is registered with
:func:`~disa_iql.study.registry.register_study`; its options are a dataclass
(:class:`~disa_iql.study.spec.StudyOptions`), the Hydra config ``study/<name>``
(``docs/studies.md`` shows one)."""

from __future__ import annotations

from typing import ClassVar

from disa_iql.study.render import default_report
from disa_iql.study.results import Results
from disa_iql.study.spec import (
    RETURN,
    STEPS,
    SUCCESS,
    UNSEEN,
    Arm,
    Context,
    Contrast,
    Metric,
    StudyOptions,
)


class Study:
    """A study's spec: override what differs. The default report gives, per task, every
    cell's :attr:`metrics` (mean, 95% CI), the :meth:`contrasts` with their verdicts, and a
    bar chart of the first metric."""

    name: ClassVar[str]
    title: ClassVar[str]
    Options: ClassVar[type] = StudyOptions
    metrics: ClassVar[tuple[Metric, ...]] = (SUCCESS, UNSEEN, RETURN, STEPS)

    def arms(self, ctx: Context) -> list[Arm]:
        """The study's arms (default: the profile's settings alone)."""
        return [Arm("defaults")]

    def prepare(self, ctx: Context) -> None:
        """What runs before training (e.g. a calibration); also called with ``report_only``."""

    def contrasts(self, ctx: Context) -> list[Contrast]:
        """The contrasts the default report reads (default: none)."""
        return []

    def report(self, r: Results) -> list[str]:
        """The report's body (Markdown lines) below the header."""
        return default_report(r, self.metrics, self.contrasts(r.ctx))
