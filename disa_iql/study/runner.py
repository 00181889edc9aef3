"""One runner for every study: its cells, their content-addressed run directories, the missing
runs launched as Hydra multiruns of the training app (or by an external runner), the finished
ones collected.

A cell is an arm's algorithm on a task; its training overrides compose to one training config
whose key (:func:`~disa_iql.train.runkey.run_key`) names its run directories
``<store>/<task>/<run tag>-<key>_seed<k>``: a run two studies share is trained once and found
by both. Finished runs are looked up in every store (``runs_dir`` first, then read-only ones
such as the committed ``results/runs``); the missing ones are trained into ``runs_dir``, one
multirun per arm, with any Hydra launcher. Rerunning resumes (finished runs are kept).
"""

from __future__ import annotations

import os
import statistics
import time
from contextlib import nullcontext
from dataclasses import dataclass
from itertools import product
from pathlib import Path
from typing import ClassVar

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

from disa_iql.algorithms import algo_label, algorithm_spec
from disa_iql.study.launch import (
    StudyError,
    algo_name,
    multirun_jobs,
    profile_overrides,
    run_command,
    training_commands,
)
from disa_iql.study.records import CellRuns, Run, read_run
from disa_iql.study.spec import Arm, Context
from disa_iql.train.runkey import REPO_ROOT, resolved, run_subdir

CONFIG_DIR = str(REPO_ROOT / "conf")


@dataclass(frozen=True)
class Cell:
    """An arm's algorithm (``algo``: an algo config, e.g. ``cql_fast``) on a task."""

    arm: Arm
    task: str
    algo: str

    @property
    def name(self) -> str:
        """The algorithm's registry name (``cql`` for ``cql_fast``)."""
        return algo_name(self.algo)

    def overrides(self, ctx: Context) -> list[str]:
        """The training overrides of this cell's runs (without ``seed``)."""
        own = list(self.arm.overrides_of(self.name))
        penalised = algorithm_spec(self.name).penalised
        penalty = (
            [] if not penalised or _sets(own, "penalty") else [f"penalty={ctx.profile.penalty}"]
        )
        return [
            f"algo={self.algo}",
            *penalty,
            f"task={self.task}",
            *profile_overrides(ctx.profile),
            *own,
            *(ctx.profile.get("algo_overrides") or {}).get(self.algo, []),
        ]


def _sets(overrides: list[str], key: str) -> bool:
    return any(o.split("=", 1)[0].lstrip("+~") == key for o in overrides)


class ExternalRunner:
    """Trains an arm with another library (e.g. d3rlpy) into the stores' ``<name>/`` folder."""

    name: ClassVar[str]

    def subdir(self, ctx: Context, cell: Cell) -> str:
        """The run directory of ``cell`` relative to a store, before ``_seed<k>``."""
        raise NotImplementedError

    def read(self, path: Path, seed: int, cell: Cell) -> Run | None:
        """The finished run in ``path``, ``None`` if it has not finished."""
        raise NotImplementedError

    def train(self, ctx: Context, runs: list[tuple[Cell, int, Path]]) -> None:
        """Train the missing ``(cell, seed, run dir)``."""
        raise NotImplementedError


RUNNERS: dict[str, ExternalRunner] = {}


def register_runner(cls: type[ExternalRunner]) -> type[ExternalRunner]:
    """Class decorator: ``cls()`` runs the arms with ``runner=<its name>``."""
    RUNNERS[cls.name] = cls()
    return cls


def grid(arms: list[Arm], ctx: Context) -> list[Cell]:
    """Every cell: arms x their tasks x their algorithms, in that order."""
    return [
        Cell(arm, task, algo)
        for arm in arms
        for task in (arm.tasks or ctx.tasks)
        for algo in (arm.algos or ctx.algos)
    ]


def subdirs(ctx: Context, cells: list[Cell]) -> dict[Cell, str]:
    """Each cell's run directory relative to a store, before ``_seed<k>``: the training
    app's (its composed config's key) or its external runner's."""
    out = {}
    inside = GlobalHydra.instance().is_initialized()  # in an app of this config dir
    with nullcontext() if inside else initialize_config_dir(CONFIG_DIR, version_base="1.3"):
        for cell in cells:
            if cell.arm.runner != "train":
                out[cell] = RUNNERS[cell.arm.runner].subdir(ctx, cell)
                continue
            cfg = compose("train", overrides=[*cell.overrides(ctx), "seed=0"])
            out[cell] = run_subdir(resolved(cfg)).removesuffix("_seed0")
    return out


def find(ctx: Context, cell: Cell, subdir: str, seed: int) -> tuple[Run | None, Path]:
    """The finished run of ``cell`` and ``seed`` in the first store holding it (else ``None``)
    and where it is or is to be trained."""
    for store in ctx.stores:
        path = Path(store) / f"{subdir}_seed{seed}"
        run = (
            read_run(path, seed)
            if cell.arm.runner == "train"
            else (RUNNERS[cell.arm.runner].read(path, seed, cell))
        )
        if run is not None:
            return run, path
    return None, Path(ctx.runs_dir) / f"{subdir}_seed{seed}"


def collect(
    ctx: Context, cells: list[Cell], where: dict[Cell, str]
) -> dict[tuple[str, str, str], CellRuns]:
    """``(arm, task, algo)`` -> the cell's finished runs and missing seeds."""
    out = {}
    for cell in cells:
        found = out.setdefault(
            (cell.arm.label, cell.task, cell.name), CellRuns(cell.arm.label, cell.task, cell.name)
        )
        for seed in ctx.seeds:
            run, _ = find(ctx, cell, where[cell], seed)
            (found.runs.append(run) if run else found.missing.append(seed))
    return out


def missing(
    ctx: Context, cells: list[Cell], where: dict[Cell, str]
) -> list[tuple[Cell, int, Path]]:
    """The ``(cell, seed, run dir)`` without a finished run in any store."""
    out = []
    for cell, seed in product(cells, ctx.seeds):
        run, path = find(ctx, cell, where[cell], seed)
        if run is None:
            out.append((cell, seed, path))
    return out


Job = tuple[str, list[str], list[str], list[int], str | None, tuple[str, ...]]


def commands(
    ctx: Context, todo: list[tuple[Cell, int, Path]], launcher: str, n_jobs: int
) -> list[tuple[str, list[str]]]:
    """``(label, multirun)`` training ``todo`` (the training app's cells): per arm and set of
    overrides, one grid of the missing algorithms x tasks x seeds where that is exactly what
    is missing (else one per algorithm and task); arms that differ in one override's value
    only (``penalty=tv``, ``penalty=kl``) share one multirun sweeping it."""
    jobs: list[Job] = []
    for arm in dict.fromkeys(c.arm for c, _, _ in todo if c.arm.runner == "train"):
        penalty = None if _sets(list(arm.overrides), "penalty") else ctx.profile.penalty
        groups: dict[tuple[str, ...], list[tuple[Cell, int]]] = {}
        for c, s, _ in todo:
            if c.arm == arm:
                groups.setdefault(arm.overrides_of(c.name), []).append((c, s))
        for own, mine in groups.items():
            algos = list(dict.fromkeys(c.algo for c, _ in mine))
            tasks = list(dict.fromkeys(c.task for c, _ in mine))
            seeds = sorted({s for _, s in mine})
            if len(mine) == len(algos) * len(tasks) * len(seeds):
                jobs.append((arm.label, algos, tasks, seeds, penalty, own))
                continue
            for a, t in dict.fromkeys((c.algo, c.task) for c, _ in mine):
                found = sorted(s for c, s in mine if (c.algo, c.task) == (a, t))
                jobs.append((arm.label, [a], [t], found, penalty, own))
    store = Path(ctx.runs_dir).resolve()
    return [
        (label, c)
        for label, algos, tasks, seeds, penalty, own in merged(jobs)
        for c in training_commands(
            ctx.profile,
            store,
            launcher,
            n_jobs,
            algos=algos,
            tasks=tasks,
            seeds=seeds,
            penalty=penalty,
            overrides=own,
        )
    ]


def merged(jobs: list[Job]) -> list[Job]:
    """``jobs`` with those that differ in one plain override value only made one sweep."""
    out: list[Job] = []
    for job in jobs:
        for k, other in enumerate(out):
            a, b = other[5], job[5]
            diff = [i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y]
            if other[1:5] != job[1:5] or len(a) != len(b) or len(diff) != 1:
                continue
            (key, old), (key2, new) = (o.split("=", 1) for o in (a[diff[0]], b[diff[0]]))
            if key == key2 and not any(ch in old + new for ch in "[]()'\" {}$") and "," not in new:
                sweep = (*a[: diff[0]], f"{key}={old},{new}", *a[diff[0] + 1 :])
                out[k] = (f"{other[0]}, {job[0]}", *other[1:5], sweep)
                break
        else:
            out.append(job)
    return out


def train(ctx: Context, todo: list[tuple[Cell, int, Path]], launcher: str, n_jobs: int) -> None:
    """Train ``todo``: the external runners' runs, then the training app's multiruns in turn
    (progress printed); a multirun that fails is reported and the next goes on."""
    for name in dict.fromkeys(c.arm.runner for c, _, _ in todo if c.arm.runner != "train"):
        RUNNERS[name].train(ctx, [t for t in todo if t[0].arm.runner == name])
    steps = commands(ctx, todo, launcher, n_jobs)
    total, done, finished, t0 = sum(multirun_jobs(c) for _, c in steps), 0, 0, time.perf_counter()
    for k, (label, command) in enumerate(steps, 1):
        size = multirun_jobs(command)
        print(
            f"[grid] multirun {k}/{len(steps)} ({label}): training jobs {done + 1}-"
            f"{done + size} of {total}",
            flush=True,
        )
        done += size
        try:
            run_command(command)
            finished += 1
        except StudyError as error:
            print(f"{label} failed: {error}; going on", flush=True)
    minutes = (time.perf_counter() - t0) / 60
    print(
        f"[grid] {finished} of {len(steps)} multiruns ({total} training jobs) ended without "
        f"error in {minutes:.1f} min",
        flush=True,
    )


def dry_run(
    ctx: Context,
    cells: list[Cell],
    where: dict[Cell, str],
    found: dict[tuple[str, str, str], CellRuns],
    n_jobs: int,
) -> str:
    """The cells (finished / missing seeds), the missing runs and the projected wall time:
    each missing run at the median training time of the study's finished runs of its
    algorithm, ``n_jobs`` at a time."""
    lines, seconds, unknown = [], 0.0, 0
    times: dict[str, list[float]] = {}
    for c in found.values():
        times.setdefault(c.algo, []).extend(r.train_s for r in c.runs if r.train_s > 0)
    for cell in cells:
        c = found[(cell.arm.label, cell.task, cell.name)]
        lines.append(
            f"{cell.arm.label} | {cell.task} | {algo_label(cell.name)} | "
            f"{where[cell]} | {len(c.runs)} finished, missing seeds {c.missing}"
        )
        if c.missing and times.get(cell.name):
            seconds += len(c.missing) * statistics.median(times[cell.name])
        else:
            unknown += len(c.missing)
    n_missing = sum(len(c.missing) for c in found.values())
    jobs = os.cpu_count() or 1 if n_jobs < 1 else n_jobs
    lines.append(
        f"{len(cells)} cells, {n_missing} missing runs; projected wall time "
        f"{seconds / jobs / 60:.1f} min at {jobs} jobs at a time"
        + (f" ({unknown} runs of algorithms without a finished run not counted)" if unknown else "")
    )
    return "\n".join(lines)
