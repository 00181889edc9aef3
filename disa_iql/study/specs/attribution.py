"""The attribution study (``make attribute``): which of the authors' released-code choices
(docs/design.md section 8) produce their DiSA-IQL gain over IQL.

``protocol=authors`` makes every choice of :data:`SWITCHES` as the released code does;
``protocol=standard`` makes none. A row of the study is a protocol with at most one switch
flipped: ``authors`` with one switch set back to the project's choice, or (``reverse``)
``standard`` with one switch set to the authors'. Every row trains the reference and the
penalised algorithm (``algos``: IQL and DiSA-IQL) on every task and seed; a switch that only
DiSA-IQL reads leaves the IQL runs of its row those of its protocol (the same config, so the
same runs). The report gives, per row, both algorithms' success, unseen-half success, return
and steps, DiSA - IQL with its 95% CI, and how much of the ``authors`` gain each flip
removes (a difference of differences with its CI).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from matplotlib.figure import Figure

from disa_iql.algorithms import algo_label, algorithm_spec
from disa_iql.study import RETURN, STEPS, SUCCESS, UNSEEN, Arm, Study, StudyOptions, register_study
from disa_iql.study.launch import StudyError, algo_name
from disa_iql.study.render import bar_panel, md_table, save_figure
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.spec import Context, resolved, verdict
from disa_iql.study.stats import Estimate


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
    Switch(
        "penalty",
        "penalty: alpha sqrt(2 / (N + 1)) with every N = 1 (a constant alpha)",
        ("algo.penalty.kl_form=true", "algo.penalty.unit_counts=true"),
        ("algo.penalty.kl_form=false", "algo.penalty.unit_counts=false"),
        True,
    ),
    Switch(
        "alpha_schedule",
        "alpha schedule: T_max = 1e6 (alpha barely decays)",
        ("algo.alpha_horizon=1000000",),
        ("algo.alpha_horizon=null",),
        True,
    ),
    Switch(
        "actor_temperature",
        "actor weight exp(A / 3) (inverse temperature 1/3)",
        ("algo.temperature=0.3333333333333333",),
        ("algo.temperature=3.0",),
        True,
    ),
    Switch(
        "q_function",
        "V loss and actor on the online ensemble-mean Q; Q loss on the mean",
        ("algo.q_estimate=mean_online", "algo.qvalue_fit=ensemble_mean"),
        ("algo.q_estimate=min_target", "algo.qvalue_fit=per_member"),
        True,
    ),
    Switch(
        "reward",
        "rewards (r + 1) / 2 (d3rlpy MinMaxRewardScaler(-1, 1))",
        ("preprocess.reward=authors",),
        ("preprocess.reward=scale",),
    ),
    TIME_LIMIT,
)
SWITCH_NAMES = tuple(s.name for s in SWITCHES)
#: the switches of the authors' CQL (``conf/protocol_algo/authors_cql.yaml``, section 8.2)
CQL_SWITCHES = (
    Switch(
        "cql_reward",
        "CQL rewards r / 50 (their CQL script)",
        ("preprocess.reward=authors_cql",),
        ("preprocess.reward=scale",),
    ),
    Switch(
        "cql_backup",
        "CQL max-Q backup: max_j min_i Q'(s', a_j), no entropy term",
        ("algo.max_q_backup=true",),
        ("algo.max_q_backup=false",),
    ),
    Switch(
        "cql_lagrange",
        "CQL conservative term x Lagrange alpha' (from 1, threshold 0)",
        ("algo.with_lagrange=true",),
        ("algo.with_lagrange=false",),
    ),
    TIME_LIMIT,
)
PROTOCOLS = ("authors", "standard")
#: the authors' own fork on our default ``ood`` files (their data handling, 20 000 steps,
#: lr 3e-4, seeds 0 and 1; docs/design.md section 8.4), success in %: algorithm ->
#: (all goals, unseen half)
AUTHORS_FORK_OOD = {"iql": ((95.0, 95.2), (91.0, 91.0)), "disa_iql": ((97.2, 98.4), (94.8, 97.8))}
PARTS = (
    ("all goals", replace(SUCCESS, label="success")),
    ("unseen half", replace(UNSEEN, label="unseen half")),
)


def switches_of(algo: str) -> tuple[Switch, ...]:
    """The switches of ``protocol=authors`` that change the runs of ``algo`` (a registry
    name): CQL's own (:data:`CQL_SWITCHES`), else those of :data:`SWITCHES` it reads."""
    if algo == "cql":
        return CQL_SWITCHES
    penalised = algorithm_spec(algo).penalised
    return tuple(s for s in SWITCHES if penalised or not s.penalised_only)


@dataclass(frozen=True)
class Row:
    """A protocol with at most one switch set to the other protocol's choice, or with
    ``extra`` overrides for the penalised algorithm only (a hypothesis beyond the switches)."""

    protocol: str  # "authors" | "standard"
    flipped: Switch | None = None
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
        return self.flipped is not None or bool(self.extra)

    @property
    def target(self) -> str:
        """The protocol the flipped switch takes its choice from."""
        return PROTOCOLS[1 - PROTOCOLS.index(self.protocol)]

    def flips(self, algo: str) -> bool:
        """Whether the row changes ``algo``'s runs (else they are the protocol's)."""
        if self.extra:
            return algorithm_spec(algo).penalised
        f = self.flipped
        return f is not None and (not f.penalised_only or algorithm_spec(algo).penalised)

    def overrides(self, algo: str) -> tuple[str, ...]:
        """Training overrides of ``algo`` (a registry name) in this row."""
        if not self.flips(algo):
            return (f"protocol={self.protocol}",)
        changed = self.extra or getattr(self.flipped, self.target)
        return (f"protocol={self.protocol}", *changed)

    def arm(self, algos: list[str]) -> Arm:
        base = (f"protocol={self.protocol}",)
        only = {a: self.overrides(a)[1:] for a in map(algo_name, algos)}
        return Arm(self.label, base, only={a: o for a, o in only.items() if o})


def study_rows(switches: list[str], reverse: bool, extra: list[list[str]] = ()) -> list[Row]:
    """``authors``, ``standard``, then ``authors`` with each of ``switches`` flipped, then
    (``reverse``) ``standard`` with each flipped, then ``authors`` plus each of ``extra``."""
    if unknown := sorted(set(switches) - set(SWITCH_NAMES)):
        raise ValueError(f"study.switches: unknown {unknown}; valid: {', '.join(SWITCH_NAMES)}")
    chosen = [s for s in SWITCHES if s.name in switches]
    rows = [Row("authors"), Row("standard"), *(Row("authors", s) for s in chosen)]
    rows += [Row("standard", s) for s in chosen] if reverse else []
    return rows + [Row("authors", extra=tuple(e)) for e in extra]


@dataclass
class AttributionOptions(StudyOptions):
    algos: list[str] | None = field(default_factory=lambda: ["iql", "disa_iql"])  # ref, penalised
    tasks: list[str] | None = field(default_factory=lambda: ["ood"])
    seeds: list[int] | None = field(default_factory=lambda: [0, 1, 2])
    switches: list[str] = field(default_factory=lambda: list(SWITCH_NAMES))  # flipped one by one
    reverse: bool = False  # also flip each from `standard`
    extra: list[list[str]] = field(default_factory=list)  # `authors` + these, penalised only


def signed(e: Estimate | None, unit: str = "") -> str:
    """``+mean [+low, +high]<unit>``, or the mean with the one-seed verdict."""
    if e is not None and e.n < 2:
        return f"{e.mean:+.1f}{unit}, {verdict(e)}"
    return format_estimate(e, 1, signed=True) + (unit if e else "")


def task_tables(r: Results, task: str, rows: list[Row], algos: list[str]) -> list[str]:
    """The gain table (success, unseen half, penalised - reference) and the return / steps
    table of ``task``."""
    ref, pen = algos
    parts = [
        m
        for _, m in PARTS
        if any(r.values(r.cell(w.label, task, a), m).size for w in rows for a in algos)
        or m is PARTS[0][1]
    ]
    head = ["row"]
    for m in parts:
        head += [
            f"{algo_label(ref)} {m.title}",
            f"{algo_label(pen)} {m.title}",
            f"{algo_label(pen)} - {algo_label(ref)} (points)",
        ]
    body = []
    for w in rows:
        cells = []
        for m in parts:
            cells += [r.text(r.cell(w.label, task, a), m, note=True) for a in algos]
            cells.append(signed(r.diff(r.cell(w.label, task, pen), r.cell(w.label, task, ref), m)))
        body.append([w.label, *cells])
    more = (replace(RETURN, label="return"), replace(STEPS, label="steps"))
    second = [
        [w.label, *(r.text(r.cell(w.label, task, a), m, note=True) for m in more for a in algos)]
        for w in rows
    ]
    return [
        *md_table(head, body),
        "",
        *md_table(["row", *(f"{algo_label(a)} {m.label}" for m in more for a in algos)], second),
    ]


def fork_check(r: Results, task: str, algos: list[str]) -> list[str]:
    """The ``authors`` row against the authors' own fork (:data:`AUTHORS_FORK_OOD`)."""
    if task != "ood":
        return []
    out = []
    for a in (a for a in algos if a in AUTHORS_FORK_OOD):
        for (what, m), fork in zip(PARTS, AUTHORS_FORK_OOD[a], strict=True):
            if (e := r.estimate(r.cell("authors", task, a), m)) is not None:
                inside = "inside" if e.low <= np.mean(fork) <= e.high else "outside"
                out.append(
                    f"{algo_label(a)} {what}: ours {format_estimate(e, 1)}, the fork "
                    f"{np.mean(fork):.1f} (seeds {fork[0]:.1f}, {fork[1]:.1f}): {inside} our CI."
                )
    if all(a in AUTHORS_FORK_OOD for a in algos):
        for i, (what, m) in enumerate(PARTS):
            g = r.diff(r.cell("authors", task, algos[1]), r.cell("authors", task, algos[0]), m)
            fork = np.mean(AUTHORS_FORK_OOD[algos[1]][i]) - np.mean(AUTHORS_FORK_OOD[algos[0]][i])
            if g is not None and g.n >= 2:
                inside = "inside" if g.low <= fork <= g.high else "outside"
                out.append(
                    f"Gain, {what}: ours {signed(g)}, the fork {fork:+.1f}: {inside} our CI."
                )
    return out


def reading(r: Results, task: str, rows: list[Row], algos: list[str]) -> list[str]:
    """Generated: the gain of each protocol, what each flip does to the gain (a difference
    of differences), and which switches carry the ``authors`` gain."""
    ref, pen = algos
    out, carriers = [], []
    for w in rows:
        cell = {(a, lbl): r.cell(lbl, task, a) for a in algos for lbl in (w.label, w.protocol)}
        if not w.is_variant:
            parts = [
                f"{what} {signed(g)}" + (f" ({verdict(g)})" if g.n >= 2 else "")
                for what, m in (("success", PARTS[0][1]), ("unseen half", PARTS[1][1]))
                if (g := r.diff(cell[pen, w.label], cell[ref, w.label], m)) is not None
            ]
            if parts:
                out.append(
                    f"`{w.label}`: {algo_label(pen)} - {algo_label(ref)} " + "; ".join(parts) + "."
                )
            out += fork_check(r, task, algos) if w == Row("authors") else []
            continue
        terms = [
            (cell[ref, w.label], -1.0),
            (cell[pen, w.label], 1.0),
            (cell[ref, w.protocol], 1.0),
            (cell[pen, w.protocol], -1.0),
        ]
        if (change := r.combine(terms, SUCCESS)) is None:
            continue
        own = r.diff(cell[pen, w.label], cell[pen, w.protocol], SUCCESS)
        out.append(
            f"`{w.label}`: the gain changes by {signed(change, ' points')}"
            + (f" ({verdict(change)})" if change.n >= 2 else "")
            + f"; {algo_label(pen)} alone {signed(own)}."
        )
        if resolved(change) and w.flipped and w.protocol == "authors" and change.mean < 0:
            carriers.append(w.flipped.name)
    if any(w.flipped is not None and w.protocol == "authors" for w in rows):
        names = ", ".join(f"`{c}`" for c in carriers) or "none at this precision"
        out.append(
            "Switches whose flip to the project's choice removes part of the `authors` "
            f"gain (CI of the change below 0): {names}."
        )
    return out


def plot(r: Results, task: str, rows: list[Row], algos: list[str]):
    """Left: success per row and algorithm (mean, 95% CI); right: the gain per row."""
    labels = [w.label for w in rows]
    fig = Figure(figsize=(11, 0.45 * len(labels) + 1.6))
    left, right = fig.subplots(1, 2, sharey=True)
    bar_panel(
        left,
        labels,
        {algo_label(a): [r.estimate(r.cell(w, task, a), SUCCESS) for w in labels] for a in algos},
        horizontal=True,
        colors={algo_label(a): algorithm_spec(a).color for a in algos},
    )
    left.set(xlabel="success rate (%)", title=f"{task}: success per row (mean, 95% CI)")
    gains = {
        what: [r.diff(r.cell(w, task, algos[1]), r.cell(w, task, algos[0]), m) for w in labels]
        for what, m in PARTS
    }
    bar_panel(right, labels, {k: v for k, v in gains.items() if any(v)}, horizontal=True)
    right.axvline(0, color="k", lw=0.8)
    right.set(
        xlabel=f"{algo_label(algos[1])} - {algo_label(algos[0])} (points)",
        title="gain per row (mean, 95% CI)",
    )
    return save_figure(fig, r.out / "figures" / f"attribution_{task}.png")


@register_study
class Attribution(Study):
    name = "attribution"
    title = "Attribution: which of the authors' choices carry the DiSA-IQL gain"
    Options = AttributionOptions

    def rows(self, ctx: Context) -> list[Row]:
        o = ctx.options
        algos = [algo_name(a) for a in ctx.algos]
        if len(algos) != 2 or not algorithm_spec(algos[1]).penalised or "cql" in algos:
            raise StudyError(
                f"study.algos={list(ctx.algos)}: give two, the reference and a "
                "penalised algorithm, e.g. [iql, disa_iql] (CQL has switches of "
                "its own: CQL_SWITCHES)"
            )
        try:
            return study_rows(list(o.switches), o.reverse, [list(e) for e in o.extra])
        except ValueError as error:
            raise StudyError(str(error)) from None

    def arms(self, ctx: Context) -> list[Arm]:
        return [w.arm(ctx.algos) for w in self.rows(ctx)]

    def report(self, r: Results) -> list[str]:
        rows, algos = self.rows(r.ctx), [algo_name(a) for a in r.ctx.algos]
        switches = [
            [
                f"`{s.name}`",
                s.row,
                f"`{' '.join(s.authors)}`",
                f"`{' '.join(s.standard)}`",
                "DiSA-IQL only" if s.penalised_only else "both",
            ]
            for s in SWITCHES
            if any(w.flipped == s for w in rows)
        ]
        lines = [
            "## Rows",
            "",
            "`authors`: `protocol=authors`, every choice of the authors' released code "
            "(docs/design.md section 8); `standard`: the project's defaults; `authors, "
            "<switch> standard`: `authors` with that one switch set to the project's choice "
            "(`standard, <switch> authors`: the reverse). A switch only DiSA-IQL reads "
            "leaves its row's IQL runs those of the protocol; an `authors + <overrides>` row "
            "changes DiSA-IQL only (a hypothesis beyond the switches). The gain is DiSA-IQL "
            "minus IQL in points, with the 95% bootstrap CI over seeds; the change of the "
            "gain is a difference of differences.",
            "",
            *md_table(
                ["switch", "docs/design.md 8.1", "authors", "standard", "read by"], switches, left=5
            ),
            "",
        ]
        for task in r.ctx.tasks:
            png = plot(r, task, rows, algos)
            lines += [
                f"## {task}",
                "",
                *task_tables(r, task, rows, algos),
                "",
                "Reading:",
                "",
                *(f"- {x}" for x in reading(r, task, rows, algos)),
                "",
                f"![attribution {task}]({png.relative_to(r.out)})",
                "",
            ]
        return lines
