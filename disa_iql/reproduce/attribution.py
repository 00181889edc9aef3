"""The attribution study (``what=attribution``, ``make attribute``): which of the authors'
released-code choices (docs/design.md section 8) produce their DiSA-IQL gain over IQL.

``protocol=authors`` (``conf/protocol/authors.yaml`` and, for DiSA-IQL,
``conf/protocol_algo/authors_disa_iql.yaml``) makes every choice of :data:`SWITCHES` as the
released code does; ``protocol=standard`` makes none. Each switch is a few training overrides,
so a row of the study is a protocol with at most one switch flipped: ``authors`` with one
switch set back to the project's choice, or (``profile.attribution_reverse``) ``standard``
with one switch set to the authors'. Every row trains the reference and the penalised
algorithm of ``profile.attribution_algos`` (IQL and DiSA-IQL) on every task and seed, in
``<sweep dir>/attribution/<row slug>/`` (the ``standard`` row is the grid's own runs). A
switch that only DiSA-IQL reads leaves the IQL runs of its row those of its protocol.

The report gives, per row, both algorithms' success, unseen-half success, return and steps,
DiSA - IQL with its 95% CI, and how much of the ``authors`` gain each flip removes (a
difference of differences with its CI): the reading says which switches carry the gain.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from disa_iql.algorithms import algo_label, algorithm_spec
from disa_iql.reproduce.collect import Cell, CellRuns, collect
from disa_iql.reproduce.figures import save_figure
from disa_iql.reproduce.stats import Estimate, bootstrap_ci, bootstrap_contrast, bootstrap_diff
from disa_iql.reproduce.tables import format_estimate


@dataclass(frozen=True)
class Switch:
    """One row of docs/design.md section 8 as training overrides: ``authors`` sets the
    released code's choice, ``standard`` the project's; ``penalised_only``: only a penalised
    algorithm (DiSA-IQL) reads it."""

    name: str
    row: str  # the docs/design.md section 8 row
    authors: tuple[str, ...]
    standard: tuple[str, ...]
    penalised_only: bool = False


TIME_LIMIT = Switch(
    "time_limit",
    "time limits as terminals",
    ("preprocess.time_limit=terminal",),
    ("preprocess.time_limit=truncation",),
)
#: every switch of ``protocol=authors``, in the order of docs/design.md section 8.1 (tests
#: check that applying all of them to one protocol gives the other)
SWITCHES = (
    Switch("penalty", "penalty: alpha sqrt(2 / (N + 1)) with every N = 1 (a constant alpha)",
           ("algo.penalty.kl_form=true", "algo.penalty.unit_counts=true"),
           ("algo.penalty.kl_form=false", "algo.penalty.unit_counts=false"), True),
    Switch("alpha_schedule", "alpha schedule: T_max = 1e6 (alpha barely decays)",
           ("algo.alpha_horizon=1000000",), ("algo.alpha_horizon=null",), True),
    Switch("actor_temperature", "actor weight exp(A / 3) (inverse temperature 1/3)",
           ("algo.temperature=0.3333333333333333",), ("algo.temperature=3.0",), True),
    Switch("q_function", "V loss and actor on the online ensemble-mean Q; Q loss on the mean",
           ("algo.q_estimate=mean_online", "algo.qvalue_fit=ensemble_mean"),
           ("algo.q_estimate=min_target", "algo.qvalue_fit=per_member"), True),
    Switch("reward", "rewards (r + 1) / 2 (d3rlpy MinMaxRewardScaler(-1, 1))",
           ("preprocess.reward=authors",), ("preprocess.reward=scale",)),
    TIME_LIMIT,
)  # fmt: skip
SWITCH_NAMES = tuple(s.name for s in SWITCHES)
#: the switches of the authors' CQL (``conf/protocol_algo/authors_cql.yaml``), its own rows
#: of docs/design.md section 8.2 beside the shared time limits; the study itself is of IQL
#: and DiSA-IQL
CQL_SWITCHES = (
    Switch("cql_reward", "CQL rewards r / 50 (their CQL script)",
           ("preprocess.reward=authors_cql",), ("preprocess.reward=scale",)),
    Switch("cql_backup", "CQL max-Q backup: max_j min_i Q'(s', a_j), no entropy term",
           ("algo.max_q_backup=true",), ("algo.max_q_backup=false",)),
    Switch("cql_lagrange", "CQL conservative term x Lagrange alpha' (from 1, threshold 0)",
           ("algo.with_lagrange=true",), ("algo.with_lagrange=false",)),
    TIME_LIMIT,
)  # fmt: skip


def switches_of(algo: str) -> tuple[Switch, ...]:
    """The switches of ``protocol=authors`` that change the runs of ``algo`` (a registry
    name): CQL's own (:data:`CQL_SWITCHES`), else those of :data:`SWITCHES` it reads."""
    if algo == "cql":
        return CQL_SWITCHES
    penalised = algorithm_spec(algo).penalised
    return tuple(s for s in SWITCHES if penalised or not s.penalised_only)


PROTOCOLS = ("authors", "standard")

#: the authors' own fork on our default ``ood`` files (their data handling, 20 000 steps,
#: lr 3e-4, seeds 0 and 1; docs/design.md section 8.4), success in %: algorithm ->
#: (all goals, unseen half)
AUTHORS_FORK_OOD = {
    "iql": ((95.0, 95.2), (91.0, 91.0)),
    "disa_iql": ((97.2, 98.4), (94.8, 97.8)),
}


@dataclass(frozen=True)
class Row:
    """A protocol with at most one switch set to the other protocol's choice."""

    protocol: str  # "authors" | "standard"
    flipped: Switch | None = None
    #: overrides added on top of the protocol for the penalised algorithm only (a
    #: hypothesis outside the switches, ``profile.attribution_extra``)
    extra: tuple[str, ...] = ()

    @property
    def label(self) -> str:
        if self.extra:
            return f"{self.protocol} + " + " ".join(o.rsplit(".", 1)[-1] for o in self.extra)
        if self.flipped is None:
            return self.protocol
        return f"{self.protocol}, {self.flipped.name} {self.target}"

    @property
    def is_variant(self) -> bool:
        """Whether the row changes its protocol (a flipped switch or extra overrides)."""
        return self.flipped is not None or bool(self.extra)

    @property
    def target(self) -> str:
        """The protocol the flipped switch takes its choice from."""
        return PROTOCOLS[1 - PROTOCOLS.index(self.protocol)]

    def flips(self, algo: str) -> bool:
        """Whether the row changes ``algo``'s runs (else they are the protocol's)."""
        if self.extra:
            return algorithm_spec(algo).penalised
        return self.flipped is not None and (
            not self.flipped.penalised_only or algorithm_spec(algo).penalised
        )

    def overrides(self, algo: str) -> tuple[str, ...]:
        """Training overrides of ``algo`` (a registry name) in this row."""
        if not self.flips(algo):
            return (f"protocol={self.protocol}",)
        if self.extra:
            return (f"protocol={self.protocol}", *self.extra)
        assert self.flipped is not None
        return (f"protocol={self.protocol}", *getattr(self.flipped, self.target))

    def sweep_dir(self, sweep: Path, algo: str) -> Path:
        """Where ``algo``'s runs of this row live: the grid's own for ``standard``."""
        if not self.flips(algo):
            return sweep if self.protocol == "standard" else sweep / "attribution" / self.protocol
        if self.extra:
            slug = "__".join(o.rsplit(".", 1)[-1].replace("=", "-") for o in self.extra)
            return sweep / "attribution" / f"{self.protocol}__{slug}"
        assert self.flipped is not None
        return sweep / "attribution" / f"{self.protocol}__{self.flipped.name}-{self.target}"


def study_rows(switches: list[str], reverse: bool,
               extra: list[list[str]] = ()) -> list[Row]:  # fmt: skip
    """``authors``, ``standard``, then ``authors`` with each of ``switches`` flipped, then
    (``reverse``) ``standard`` with each flipped, then ``authors`` plus each of ``extra``."""
    unknown = sorted(set(switches) - set(SWITCH_NAMES))
    if unknown:
        raise ValueError(f"profile.attribution_switches: unknown {unknown}; valid: "
                         f"{', '.join(SWITCH_NAMES)}")  # fmt: skip
    chosen = [s for s in SWITCHES if s.name in switches]
    rows = [Row("authors"), Row("standard"), *(Row("authors", s) for s in chosen)]
    rows += [Row("standard", s) for s in chosen] if reverse else []
    return rows + [Row("authors", extra=tuple(e)) for e in extra]


def row_jobs(rows: list[Row], algos: list[str]) -> list[tuple[str, Path, tuple[str, ...]]]:
    """``(algo, sweep dir relative to the grid's, overrides)`` of every distinct training
    multirun of the study (a row's unflipped algorithms share the protocol's runs)."""
    seen: dict[tuple[str, Path], tuple[str, Path, tuple[str, ...]]] = {}
    for row in rows:
        for algo in algos:
            where = row.sweep_dir(Path(), algo)
            seen.setdefault((algo, where), (algo, where, row.overrides(algo)))
    return sorted(seen.values(), key=lambda job: algos.index(job[0]))


@dataclass
class RowRuns:
    """The finished runs of one row: ``by[(task, algo)]``."""

    row: Row
    by: dict[tuple[str, str], CellRuns]


def collect_rows(sweep: Path, rows: list[Row], algos: list[str], tasks: list[str],
                 seeds: list[int], penalty: str) -> list[RowRuns]:  # fmt: skip
    """Every row's finished runs (unfinished seeds listed as missing)."""
    out = []
    for row in rows:
        by = {}
        for task in tasks:
            for algo in algos:
                cell = Cell(task, algo, penalty)
                by[(task, algo)] = collect(row.sweep_dir(sweep, algo), [cell], seeds)[cell]
        out.append(RowRuns(row, by))
    return out


#: (column label, metric key, scale, decimals)
METRICS = (
    ("success (%)", "success_rate", 100.0, 1),
    ("unseen half (%)", "right_success_rate", 100.0, 1),
    ("return", "average_return", 1.0, 1),
    ("steps", "average_steps", 1.0, 0),
)


def _values(runs: CellRuns, key: str, scale: float) -> np.ndarray:
    if not runs.runs or key not in runs.runs[0].metrics:
        return np.array([])
    return runs.values(key) * scale


def _ci(values: np.ndarray, samples: int) -> Estimate | None:
    return bootstrap_ci(values, samples=samples) if values.size else None


def _estimate_cell(runs: CellRuns, key: str, scale: float, decimals: int, samples: int) -> str:
    """``mean [95% CI]`` of ``key`` over the finished seeds, with ``(n of m seeds)`` where
    some have not finished; ``missing`` without any."""
    return format_estimate(_ci(_values(runs, key, scale), samples), decimals) + runs.seeds_note


def gain(rr: RowRuns, task: str, algos: list[str], key: str, samples: int) -> Estimate | None:
    """Penalised minus reference algorithm (``algos`` = [reference, penalised]) of ``key``
    (a rate, in points), mean and 95% CI; ``None`` without runs on a side."""
    ref, pen = (_values(rr.by[(task, a)], key, 100.0) for a in algos)
    return bootstrap_diff(pen, ref, samples=samples) if ref.size and pen.size else None


def gain_change(rr: RowRuns, base: RowRuns, task: str, algos: list[str], key: str,
                samples: int) -> Estimate | None:  # fmt: skip
    """(penalised - reference) in ``rr`` minus the same in ``base``, points, with its CI.
    Where both rows share the reference's runs (a switch only the penalised algorithm
    reads), the reference cancels exactly and only the penalised difference is resampled."""
    ref, pen = algos
    shared = [r.path for r in rr.by[(task, ref)].runs] == [
        r.path for r in base.by[(task, ref)].runs
    ]
    used = (pen,) if shared else (ref, pen)
    groups = [_values(r.by[(task, a)], key, 100.0) for r in (rr, base) for a in used]
    if any(g.size == 0 for g in groups):
        return None
    weights = [1.0, -1.0] if shared else [-1.0, 1.0, 1.0, -1.0]
    return bootstrap_contrast(groups, weights, samples=samples)


def _signed(e: Estimate | None, decimals: int = 1, unit: str = "") -> str:
    """``+mean [+low, +high]<unit>``; no interval where a side has one seed (a bootstrap of
    one value is a zero-width interval, not a CI)."""
    if e is None:
        return "missing"
    if e.n < 2:
        return f"{e.mean:+.{decimals}f}{unit}, one seed on a side: no CI"
    return f"{e.mean:+.{decimals}f} [{e.low:+.{decimals}f}, {e.high:+.{decimals}f}]{unit}"


def _has_unseen_half(found: list[RowRuns], task: str, algos: list[str]) -> bool:
    return any(
        r.runs and "right_success_rate" in r.runs[0].metrics
        for rr in found for r in (rr.by[(task, a)] for a in algos)
    )  # fmt: skip


def task_tables(found: list[RowRuns], task: str, algos: list[str], samples: int) -> list[str]:
    """Markdown: the gain table (success, unseen half, DiSA - IQL) and the return/steps table
    of ``task``."""
    ref, pen = (algo_label(a) for a in algos)
    unseen = _has_unseen_half(found, task, algos)
    keys = [m for m in METRICS[:2] if unseen or m[1] != "right_success_rate"]
    head = ["row"]
    for label, *_ in keys:
        head += [f"{ref} {label}", f"{pen} {label}", f"{pen} - {ref} (points)"]
    lines = ["| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for rr in found:
        cells = []
        for _, key, scale, dec in keys:
            cells += [_estimate_cell(rr.by[(task, a)], key, scale, dec, samples) for a in algos]
            cells.append(_signed(gain(rr, task, algos, key, samples)))
        lines.append(f"| {rr.row.label} | " + " | ".join(cells) + " |")
    head = ["row", *(f"{algo_label(a)} {label}" for label, *_ in METRICS[2:] for a in algos)]
    lines += ["", "| " + " | ".join(head) + " |", "|---" + "|---:" * (len(head) - 1) + "|"]
    for rr in found:
        cells = [_estimate_cell(rr.by[(task, a)], key, scale, dec, samples)
                 for _, key, scale, dec in METRICS[2:] for a in algos]  # fmt: skip
        lines.append(f"| {rr.row.label} | " + " | ".join(cells) + " |")
    return lines


def _verdict(e: Estimate) -> str:
    if e.n < 2:
        return "not resolved"
    return "CI excludes 0" if e.low > 0 or e.high < 0 else "CI includes 0: not resolved"


def fork_check(rr: RowRuns, task: str, algos: list[str], samples: int) -> list[str]:
    """The ``authors`` row against the authors' own fork (:data:`AUTHORS_FORK_OOD`)."""
    if task != "ood" or rr.row != Row("authors"):
        return []
    out = []
    for algo in algos:
        if algo not in AUTHORS_FORK_OOD:
            continue
        for (what, key), fork in zip((("all goals", "success_rate"),
                                      ("unseen half", "right_success_rate")),
                                     AUTHORS_FORK_OOD[algo], strict=True):  # fmt: skip
            e = _ci(_values(rr.by[(task, algo)], key, 100.0), samples)
            if e is None:
                continue
            fork_mean = float(np.mean(fork))
            inside = "inside" if e.low <= fork_mean <= e.high else "outside"
            out.append(f"{algo_label(algo)} {what}: ours {format_estimate(e, 1)}, the fork "
                       f"{fork_mean:.1f} (seeds {fork[0]:.1f}, {fork[1]:.1f}): {inside} our "
                       "CI.")  # fmt: skip
    if all(a in AUTHORS_FORK_OOD for a in algos):
        for i, (what, key) in enumerate((("all goals", "success_rate"),
                                         ("unseen half", "right_success_rate"))):  # fmt: skip
            g = gain(rr, task, algos, key, samples)
            fork = np.mean(AUTHORS_FORK_OOD[algos[1]][i]) - np.mean(AUTHORS_FORK_OOD[algos[0]][i])
            if g is not None and g.n >= 2:
                inside = "inside" if g.low <= fork <= g.high else "outside"
                out.append(f"Gain, {what}: ours {_signed(g)}, the fork {fork:+.1f}: {inside} "
                           "our CI.")  # fmt: skip
    return out


def reading(found: list[RowRuns], task: str, algos: list[str], samples: int) -> list[str]:
    """Generated from the numbers: the gain of each protocol, what each flip does to the
    ``authors`` gain (or adds to the ``standard`` one), and which switches carry it."""
    ref, pen = (algo_label(a) for a in algos)
    by_label = {rr.row.label: rr for rr in found}
    out, carriers = [], []
    for rr in found:
        if not rr.row.is_variant:
            parts = [f"{what} {_signed(g)} ({_verdict(g)})"
                     for what, key in (("success", "success_rate"),
                                       ("unseen half", "right_success_rate"))
                     if (g := gain(rr, task, algos, key, samples)) is not None]  # fmt: skip
            if parts:
                out.append(f"`{rr.row.label}`: {pen} - {ref} " + "; ".join(parts) + ".")
            out += fork_check(rr, task, algos, samples)
            continue
        base = by_label[rr.row.protocol]
        change = gain_change(rr, base, task, algos, "success_rate", samples)
        if change is None:
            continue
        own = bootstrap_diff(
            _values(rr.by[(task, algos[1])], "success_rate", 100.0),
            _values(base.by[(task, algos[1])], "success_rate", 100.0), samples=samples,
        ) if rr.by[(task, algos[1])].runs and base.by[(task, algos[1])].runs else None  # fmt: skip
        out.append(f"`{rr.row.label}`: the gain changes by {_signed(change, unit=' points')} "
                   f"({_verdict(change)}); {pen} alone {_signed(own)}.")  # fmt: skip
        resolved = change.n >= 2 and (change.low > 0 or change.high < 0)
        if resolved and rr.row.flipped and rr.row.protocol == "authors" and change.mean < 0:
            carriers.append(rr.row.flipped.name)
    flips = [rr for rr in found if rr.row.flipped is not None and rr.row.protocol == "authors"]
    if flips:
        names = ", ".join(f"`{c}`" for c in carriers) if carriers else "none at this precision"
        out.append(f"Switches whose flip to the project's choice removes part of the `authors` "
                   f"gain (CI of the change below 0): {names}.")  # fmt: skip
    return out


def plot(path: Path, found: list[RowRuns], task: str, algos: list[str], samples: int) -> Path:
    """Left: success per row and algorithm (mean, 95% CI); right: the gain per row."""
    labels = [rr.row.label for rr in found]
    y = np.arange(len(labels))[::-1]
    fig = Figure(figsize=(11, 0.45 * len(labels) + 1.6))
    left, right = fig.subplots(1, 2, sharey=True)
    for k, algo in enumerate(algos):
        spec = algorithm_spec(algo)
        est = [_ci(_values(rr.by[(task, algo)], "success_rate", 100.0), samples) for rr in found]
        _bars(left, y + (0.2 - 0.4 * k), est, 0.38, spec.label, spec.color)
    lows = [e.low for rr in found for a in algos
            if (e := _ci(_values(rr.by[(task, a)], "success_rate", 100.0), samples))]  # fmt: skip
    left.set(xlabel="success rate (%)", title=f"{task}: success per row (mean, 95% CI)",
             xlim=(max(0.0, min(lows, default=0.0) - 5.0), 100.0))  # fmt: skip
    left.legend(fontsize=8, loc="best")
    for key, offset, name in (("success_rate", 0.2, "all goals"),
                              ("right_success_rate", -0.2, "unseen half")):  # fmt: skip
        est = [gain(rr, task, algos, key, samples) for rr in found]
        if any(e is not None for e in est):
            _bars(right, y + offset, est, 0.38, name, None)
    ref, pen = (algo_label(a) for a in algos)
    right.axvline(0, color="k", lw=0.8)
    if task == "ood" and all(a in AUTHORS_FORK_OOD for a in algos):
        fork = np.mean(AUTHORS_FORK_OOD[algos[1]][0]) - np.mean(AUTHORS_FORK_OOD[algos[0]][0])
        right.axvline(fork, color="tab:blue", ls="--", lw=1, label="authors' fork, all goals")
    right.set(xlabel=f"{pen} - {ref} (points)", title="gain per row (mean, 95% CI)")
    right.legend(fontsize=8, loc="lower right")
    left.set_yticks(y, labels)
    for ax in (left, right):
        ax.grid(axis="x", alpha=0.3)
    return save_figure(fig, path)


def _bars(ax, y: np.ndarray, estimates: list[Estimate | None], height: float, label: str,
          color: str | None) -> None:  # fmt: skip
    mean = np.array([np.nan if e is None else e.mean for e in estimates])
    err = np.array([[0, 0] if e is None else [e.mean - e.low, e.high - e.mean]
                    for e in estimates]).T  # fmt: skip
    ax.barh(y, mean, height, xerr=err, capsize=3, label=label, color=color)


def write_runs_csv(path: Path, found: list[RowRuns]) -> Path:
    """One line per finished run: row, overrides, task, algo, seed, final metrics."""
    keys = [m[1] for m in METRICS]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["row", "overrides", "task", "algo", "seed", *keys])
        for rr in found:
            for (task, algo), runs in rr.by.items():
                for r in runs.runs:
                    writer.writerow([rr.row.label, " ".join(rr.row.overrides(algo)), task, algo,
                                     r.seed, *(r.metrics.get(k, "") for k in keys)])  # fmt: skip
    return path


def switch_table(rows: list[Row]) -> list[str]:
    """Markdown: each switch, the docs/design.md section 8 row it is, and how a row flips it."""
    lines = ["| switch | docs/design.md 8.1 | authors | standard | read by |",
             "|---|---|---|---|---|"]  # fmt: skip
    for s in SWITCHES:
        if not any(r.flipped == s for r in rows):
            continue
        by = "DiSA-IQL only" if s.penalised_only else "both"
        lines.append(f"| `{s.name}` | {s.row} | `{' '.join(s.authors)}` | "
                     f"`{' '.join(s.standard)}` | {by} |")  # fmt: skip
    return lines


def write_attribution(out: Path, header: list[str], found: list[RowRuns], tasks: list[str],
                      algos: list[str], samples: int, notes: list[str]) -> Path:  # fmt: skip
    """``ATTRIBUTION.md`` (per task: tables, a reading, a figure) and ``attribution_runs.csv``
    in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    rows = [rr.row for rr in found]
    lines = [
        *header, "## Rows", "",
        "`authors`: `protocol=authors`, every choice of the authors' released code "
        "(docs/design.md section 8); `standard`: the project's defaults; "
        "`authors, <switch> standard`: `authors` with that one switch set to the project's "
        "choice (`standard, <switch> authors`: the reverse). A switch only DiSA-IQL reads "
        "leaves its row's IQL runs those of the protocol; an `authors + <overrides>` row "
        "changes DiSA-IQL only (a hypothesis beyond the switches). The gain is DiSA-IQL minus "
        "IQL in points, with the 95% bootstrap CI over seeds; the change of the gain is a "
        "difference of differences.", "",
        *switch_table(rows), "",
    ]  # fmt: skip
    for task in tasks:
        figure = plot(out / "figures" / f"attribution_{task}.png", found, task, algos, samples)
        lines += [f"## {task}", "", *task_tables(found, task, algos, samples), "", "Reading:", "",
                  *(f"- {x}" for x in reading(found, task, algos, samples)), "",
                  f"![attribution {task}]({figure.relative_to(out)})", ""]  # fmt: skip
    lines += notes
    write_runs_csv(out / "attribution_runs.csv", found)
    report = out / "ATTRIBUTION.md"
    report.write_text("\n".join(lines))
    return report
