"""What a study is made of: arms x tasks x algorithms x seeds, its options, typed metrics, and
contrasts read with one verdict wording (the spec itself: :class:`disa_iql.study.base.Study`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from disa_iql.study.stats import Estimate


@dataclass(frozen=True)
class Metric:
    """A number of a run: ``key`` of its final metrics (or ``derive`` of them), shown as
    ``label`` in ``unit`` with ``decimals``, after multiplying by ``scale`` (rates: 100)."""

    key: str
    label: str
    unit: str = ""
    decimals: int = 1
    scale: float = 1.0
    derive: Callable[[dict[str, float]], float | None] | None = field(default=None, compare=False)

    @property
    def title(self) -> str:
        """``label (unit)``."""
        return f"{self.label} ({self.unit})" if self.unit else self.label

    def of(self, metrics: dict[str, float]) -> float | None:
        """This metric of a run's ``metrics`` in display units; ``None`` where it has none."""
        value = self.derive(metrics) if self.derive else metrics.get(self.key)
        return None if value is None else value * self.scale


SUCCESS = Metric("success_rate", "success rate", "%", 1, 100.0)
SEEN = Metric("seen_success_rate", "seen", "%", 1, 100.0)
UNSEEN = Metric("unseen_success_rate", "unseen", "%", 1, 100.0)
RETURN = Metric("average_return", "average reward")
STEPS = Metric("average_steps", "average steps", decimals=0)


@dataclass(frozen=True)
class Arm:
    """One setting of a study: training ``overrides`` on top of the profile's (``only``: more
    for single algorithms), on ``tasks`` x ``algos`` (``None``: the study's), trained by
    ``runner`` (``train``: the training app; else an external runner,
    :class:`~disa_iql.study.runner.ExternalRunner`)."""

    label: str
    overrides: tuple[str, ...] = ()
    tasks: tuple[str, ...] | None = None
    algos: tuple[str, ...] | None = None
    only: Mapping[str, tuple[str, ...]] = field(default_factory=dict, hash=False)
    runner: str = "train"

    def overrides_of(self, algo: str) -> tuple[str, ...]:
        """The arm's training overrides of ``algo`` (a registry name)."""
        return (*self.overrides, *self.only.get(algo, ()))


@dataclass
class StudyOptions:
    """Options every study has; a study's own dataclass adds its fields."""

    study: str = MISSING  # the registered study (its spec) that makes the report
    name: str = "${.study}"  # the results directory: <profile.results_dir>/<name>/
    tasks: list[str] | None = None  # None: the profile's
    algos: list[str] | None = None  # algo configs; None: the profile's
    seeds: list[int] | None = None  # None: the profile's


@dataclass
class Context:
    """A study as configured: its options and the profile (resolved) it runs in."""

    options: Any  # the study's StudyOptions (a DictConfig of its schema)
    profile: dict[str, Any]
    tasks: list[str]
    algos: list[str]  # algo configs (``cql_fast``)
    seeds: list[int]
    runs_dir: str  # where missing runs are trained
    stores: list[str]  # where finished runs are looked up, runs_dir first
    report_only: bool = False
    command: str = ""
    data: dict[str, Any] = field(default_factory=dict)  # what a study's prepare() found


def verdict(e: Estimate | None) -> str:
    """How a contrast's 95% CI reads, the one wording of every report."""
    if e is None:
        return "missing"
    if e.n < 2:
        return "one seed on a side: no CI"
    return "CI excludes 0" if e.low > 0 or e.high < 0 else "CI includes 0: not resolved"


def resolved(e: Estimate | None) -> bool:
    """Whether a contrast's CI excludes 0 (with at least two seeds on every side)."""
    return e is not None and e.n >= 2 and (e.low > 0 or e.high < 0)


#: a cell of a contrast: (arm label, algorithm registry name); the task is the table's
Side = tuple[str, str]


@dataclass(frozen=True)
class Contrast:
    """A weighted sum of cell means, e.g. arm a - arm b, or (a - b) in one arm minus the same
    in another (a difference of differences)."""

    label: str
    terms: tuple[tuple[Side, float], ...]

    @classmethod
    def diff(cls, label: str, a: Side, b: Side) -> Contrast:
        """``a - b``."""
        return cls(label, ((a, 1.0), (b, -1.0)))

    @classmethod
    def diff_of_diffs(cls, label: str, a: Side, b: Side, c: Side, d: Side) -> Contrast:
        """``(a - b) - (c - d)``."""
        return cls(label, ((a, 1.0), (b, -1.0), (c, -1.0), (d, 1.0)))
