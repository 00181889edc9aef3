"""Hydra entry point of the reproduction (config ``conf/reproduce.yaml``, group ``profile``).

``python -m disa_iql.reproduce [profile=default|smoke|paper]
[what=tables|ablation|baselines|attribution|shifts]``
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from disa_iql.algorithms import ALGORITHMS, algo_label, algorithm_spec
from disa_iql.errors import reported_errors
from disa_iql.reproduce import attribution, baselines, penalty_scale, shifts
from disa_iql.reproduce.collect import Cell, CellRuns, collect
from disa_iql.reproduce.config import What  # (importing registers the schemas)
from disa_iql.reproduce.grid import (
    SHIPPED_CHECKPOINT,
    ReproduceError,
    algo_name,
    emulated_bf16,
    ensure_datasets,
    has_algo_precision,
    multirun_jobs,
    run_command,
    sweep_dir,
    training_commands,
)
from disa_iql.reproduce.report import (
    ReportContext,
    header,
    notes,
    write_ablation,
    write_report,
)
from disa_iql.runinfo import write_json
from disa_iql.train.app import CONFIG_DIR


def write_wall_time(timing_file: Path, command: str, t0: float) -> None:
    """Record the wall time of a training step (since ``t0``) next to its runs."""
    finished = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    write_json(timing_file, {"wall_s": time.perf_counter() - t0, "finished": finished,
                             "command": command})  # fmt: skip


def check_finished(report: Path, cells: list) -> Path:
    """``report`` when every cell holds all its runs; else a ``ReproduceError`` naming how many
    cells lack runs (the report of the finished ones is written first)."""
    missing = [c for c in cells if c.missing]
    print(f"report: {report}")
    if missing:
        raise ReproduceError(
            f"{len(missing)} cells lack finished runs (marked 'missing', or with their "
            f"finished seeds as '(n of m seeds)', in {report}); rerun the same command to "
            "resume them"
        )
    return report


def require_runs(cells: list, sweep: Path) -> None:
    """A ``ReproduceError`` when no cell holds a single finished run: nothing is written,
    so a wrong ``runs_dir`` never replaces a report with one of ``missing`` cells."""
    if not any(c.runs for c in cells):
        raise ReproduceError(
            f"no finished run of this study under {sweep}: no report written (the reports "
            "already there are kept); check runs_dir and profile, or run without "
            "report_only=true to train"
        )


def warn_emulated_bf16(profile: DictConfig, algos: list[str]) -> None:
    """Print a warning naming the algo configs that would run bf16 on a CPU emulating it."""
    if slow := emulated_bf16(profile, algos):
        fix = " ".join(f"'+profile.algo_overrides.{a}=[\"algo.precision=fp32\"]'"
                       for a in slow if has_algo_precision(a))  # fmt: skip
        print(f"warning: {', '.join(slow)} ask for bf16 matmuls (algo.precision or "
              "experiment.precision) and this CPU emulates them (no AMX or AVX512-BF16): their "
              "runs take 1-2x longer than in fp32 (`python benchmarks/bench_grid.py` "
              f"projects the grid here). For fp32, add {fix} (and no "
              "experiment.precision=bf16) and another runs_dir (a different run "
              "config)", flush=True)  # fmt: skip


def train_grid(steps: list[tuple[str, list[list[str]]]]) -> None:
    """Run each ``(label, training multiruns)`` step in turn, printing the grid's progress
    (multiruns and jobs done of all); a step that fails is reported and the next goes on (the
    report lists what is missing)."""
    sizes = {id(c): multirun_jobs(c) for _, commands in steps for c in commands}
    total, n_multiruns = sum(sizes.values()), len(sizes)
    started, finished, jobs_before, t0 = 0, 0, 0, time.perf_counter()
    for label, commands in steps:
        try:
            for command in commands:
                started += 1
                size = sizes[id(command)]
                jobs = f"training jobs {jobs_before + 1}-{jobs_before + size} of {total}"
                print(f"[grid] multirun {started}/{n_multiruns} ({label}): {jobs}", flush=True)
                jobs_before += size
                run_command(command)
                finished += 1
        except ReproduceError as error:
            print(f"{label} failed: {error}; going on", flush=True)
    minutes = (time.perf_counter() - t0) / 60
    ended = f"{finished} of {n_multiruns} multiruns ({total} training jobs) ended without error"
    print(f"[grid] {ended} in {minutes:.1f} min", flush=True)


def run_jobs(cfg: DictConfig, jobs: list[tuple[str, dict, Path, tuple[str, ...]]]) -> None:
    """The training multiruns of each ``(label, grid, sweep dir, overrides)`` of a study, as
    one grid (:func:`train_grid`)."""
    launch = (cfg.profile, cfg.runs_dir, cfg.launcher, cfg.n_jobs)
    steps = [
        (label, training_commands(*launch, **grid, sweep_path=where, overrides=overrides))
        for label, grid, where, overrides in jobs
    ]
    train_grid(steps)


def baseline_study(cfg: DictConfig, command: str) -> Path:
    """``what=baselines``: every variant of :mod:`disa_iql.reproduce.baselines` on every task
    (one training multirun per variant), then ``BASELINES.md``."""
    profile, tasks = cfg.profile, list(cfg.profile.tasks)
    seeds = list(profile.baseline_seeds)
    sweep = sweep_dir(cfg.runs_dir, profile)
    timing_file = sweep / "baselines" / "wall_time_baselines.json"
    if not cfg.report_only:
        ensure_datasets(profile, Path(cfg.behavior_checkpoint or SHIPPED_CHECKPOINT).resolve(),
                        tasks)  # fmt: skip
        t0 = time.perf_counter()
        jobs = [(f"variant {algo} / {v.label}",
                 dict(tasks=v.run_tasks(tasks), algos=[algo], penalties=[profile.penalty],
                      seeds=seeds), baselines.variant_sweep_dir(sweep, v), v.overrides)
                for algo, variants in baselines.VARIANTS.items() for v in variants]  # fmt: skip
        run_jobs(cfg, jobs)
        write_wall_time(timing_file, command, t0)
    found = baselines.collect_variants(sweep, tasks, seeds, profile.penalty)
    cells = [c for vr in found for c in vr.by_task.values()]
    require_runs(cells, sweep)
    grid_timing = json.loads(timing_file.read_text()) if timing_file.exists() else None
    config = OmegaConf.to_container(profile, resolve=True)
    ctx = ReportContext(config, command, seeds, sweep, grid_timing)
    out = Path(profile.results_dir).resolve()
    title = "Baselines: policy head and preprocessing of BC and IQL"
    extra = notes(out, "BASELINES_NOTES.md")
    top = header(title, ctx, cells)
    report = baselines.write_baselines(out, top, found, cfg.bootstrap_samples, extra)
    return check_finished(report, cells)


def attribution_study(cfg: DictConfig, command: str) -> Path:
    """``what=attribution``: the rows of :mod:`disa_iql.reproduce.attribution` (one training
    multirun per row and algorithm, a row's unflipped algorithm reusing its protocol's runs),
    then ``ATTRIBUTION.md``."""
    profile = cfg.profile
    tasks, seeds = list(profile.attribution_tasks), list(profile.attribution_seeds)
    algos = [algo_name(a) for a in profile.attribution_algos]
    if len(algos) != 2 or not algorithm_spec(algos[1]).penalised or "cql" in algos:
        raise ReproduceError(
            f"profile.attribution_algos={list(profile.attribution_algos)}: give two, the "
            "reference and a penalised algorithm, e.g. [iql, disa_iql] (CQL has switches of "
            "its own: attribution.CQL_SWITCHES)"
        )
    try:
        extra = [list(e) for e in profile.attribution_extra]
        rows = attribution.study_rows(list(profile.attribution_switches),
                                      profile.attribution_reverse, extra)  # fmt: skip
    except ValueError as error:
        raise ReproduceError(str(error)) from None
    sweep = sweep_dir(cfg.runs_dir, profile)
    timing_file = sweep / "attribution" / "wall_time_attribution.json"
    if not cfg.report_only:
        ensure_datasets(profile, Path(cfg.behavior_checkpoint or SHIPPED_CHECKPOINT).resolve(),
                        tasks)  # fmt: skip
        t0 = time.perf_counter()
        grid = dict(tasks=tasks, penalties=[profile.penalty], seeds=seeds)
        jobs = [(f"attribution {algo} {' '.join(overrides)}", {**grid, "algos": [algo]},
                 sweep / where, overrides)
                for algo, where, overrides in attribution.row_jobs(rows, algos)]  # fmt: skip
        run_jobs(cfg, jobs)
        write_wall_time(timing_file, command, t0)
    found = attribution.collect_rows(sweep, rows, algos, tasks, seeds, profile.penalty)
    cells = [c for rr in found for c in rr.by.values()]
    require_runs(cells, sweep)
    grid_timing = json.loads(timing_file.read_text()) if timing_file.exists() else None
    config = OmegaConf.to_container(profile, resolve=True)
    ctx = ReportContext(config, command, seeds, sweep, grid_timing)
    out = Path(profile.results_dir).resolve()
    title = "Attribution: which of the authors' choices carry the DiSA-IQL gain"
    top = header(title, ctx, cells)
    report = attribution.write_attribution(out, top, found, tasks, algos, cfg.bootstrap_samples,
                                           notes(out, "ATTRIBUTION_NOTES.md"))  # fmt: skip
    text = report.read_text()  # the summary: each task's tables and reading
    print("\n" + text[text.index(f"## {tasks[0]}") :].split("## Notes")[0].rstrip())
    return check_finished(report, cells)


def scale_study(cfg: DictConfig, sweep: Path, out: Path) -> tuple[list[str], list[CellRuns]]:
    """The penalty-scale study of ``what=ablation`` (:mod:`disa_iql.reproduce.penalty_scale`):
    calibration (once, kept in the sweep dir), one training multirun per point and one for
    the reference algorithm; returns the report section and the cells."""
    profile = cfg.profile
    task, seeds = profile.ablation_task, list(profile.ablation_seeds)
    algo, ref = algo_name(profile.ablation_algo), algo_name(profile.scale_reference)
    kinds = list(dict.fromkeys(["count", *profile.scale_penalties]))
    cal_file = sweep / "penalty_scale" / "calibration.json"
    base = [f"task={task}", f"experiment={profile.experiment}", "seed=0",
            f"data_dir={Path(profile.data_dir).resolve()}", *profile.train_overrides]  # fmt: skip
    stale = not cal_file.exists() or set(kinds) - set(penalty_scale.read_calibration(cal_file))
    if stale and not cfg.report_only:
        run_command(penalty_scale.calibration_command(base, kinds, cal_file))
    if not cal_file.exists():
        raise ReproduceError(f"no penalty calibration at {cal_file}; run without report_only")
    try:
        points = penalty_scale.scale_points(list(profile.scale_penalties),
                                            list(profile.ablation_scales),
                                            penalty_scale.read_calibration(cal_file))  # fmt: skip
    except ValueError as error:
        raise ReproduceError(str(error)) from None
    if not cfg.report_only:
        grid = dict(tasks=[task], seeds=seeds)
        jobs = [
            (
                f"penalty scale {ref}",
                {**grid, "algos": [ref], "penalties": [profile.penalty]},
                sweep,
                (),
            )
        ]
        jobs += [(f"penalty scale {' '.join(p.overrides())}",
                  {**grid, "algos": [algo], "penalties": [p.penalty]}, p.sweep_dir(sweep),
                  p.overrides()) for p in points]  # fmt: skip
        run_jobs(cfg, jobs)
    found = penalty_scale.collect_points(sweep, points, task, algo, seeds)
    reference = collect(sweep, [Cell(task, ref, profile.penalty)], seeds)
    ref_runs = next(iter(reference.values()))
    calibration = json.loads(cal_file.read_text())
    lines = penalty_scale.section(out, found, ref_runs, algo_label(ref), calibration,
                                  cfg.bootstrap_samples)  # fmt: skip
    return lines, [pr.runs for pr in found] + [ref_runs]


def reproduce(cfg: DictConfig, command: str) -> Path:
    """Datasets, the training multirun and the report of ``cfg.what``; returns the report."""
    if cfg.what == What.baselines:
        return baseline_study(cfg, command)
    if cfg.what == What.attribution:
        return attribution_study(cfg, command)
    profile = cfg.profile
    ablation = cfg.what == What.ablation
    shift = cfg.what == What.shifts
    tasks = [profile.ablation_task] if ablation else list(profile.tasks)
    tasks = list(profile.shift_tasks) if shift else tasks
    algos = [profile.ablation_algo] if ablation else list(profile.algos)
    penalties = list(profile.ablation_penalties) if ablation else [profile.penalty]
    seeds = list(profile.ablation_seeds if ablation else profile.seeds)
    names = sorted({algo_name(a) for a in algos}, key=list(ALGORITHMS).index)  # registry order
    sweep = sweep_dir(cfg.runs_dir, profile)
    timing_file = sweep / f"wall_time_{cfg.what.name}.json"
    if not cfg.report_only:
        warn_emulated_bf16(profile, algos)
        checkpoint = Path(cfg.behavior_checkpoint or SHIPPED_CHECKPOINT).resolve()
        ensure_datasets(profile, checkpoint, tasks)
        t0 = time.perf_counter()
        grid = dict(tasks=tasks, algos=algos, penalties=penalties, seeds=seeds)
        launch = (profile, cfg.runs_dir, cfg.launcher, cfg.n_jobs)
        train_grid([("training", training_commands(*launch, **grid))])  # a failure: the report
        write_wall_time(timing_file, command, t0)

    grid_timing = json.loads(timing_file.read_text()) if timing_file.exists() else None
    config = OmegaConf.to_container(profile, resolve=True)
    ctx = ReportContext(config, command, seeds, sweep, grid_timing)
    out = Path(profile.results_dir).resolve()
    if ablation:
        cells = [Cell(tasks[0], algo_name(profile.ablation_algo), p) for p in penalties]
        found = collect(sweep, cells, seeds)
        require_runs(list(found.values()), sweep)
        section, scale_cells = scale_study(cfg, sweep, out) if profile.ablation_scales else ([], [])
        report = write_ablation(out, ctx, list(found.values()), cfg.bootstrap_samples, section)
        return check_finished(report, [*found.values(), *scale_cells])
    elif shift:
        found_shifts = shifts.collect_shifts(sweep, tasks, names, profile.penalty, seeds)
        cells = [sc.runs for sc in found_shifts.values()]
        require_runs(cells, sweep)
        top = header("Harder distribution shifts: seen and unseen goals", ctx, cells)
        report = shifts.write_shifts(out, top, found_shifts, tasks, names, cfg.bootstrap_samples,
                                     notes(out, "SHIFTS_NOTES.md"))  # fmt: skip
        print("\n" + "\n".join(shifts.shift_table(found_shifts, tasks, names,
                                                 cfg.bootstrap_samples)))  # fmt: skip
        return check_finished(report, cells)
    else:
        by_task = {t: list(collect(sweep, [Cell(t, n, profile.penalty) for n in names],
                                   seeds).values()) for t in tasks}  # fmt: skip
        found = {c.cell: c for cells in by_task.values() for c in cells}
        require_runs(list(found.values()), sweep)
        report = write_report(out, ctx, by_task, cfg.bootstrap_samples, cfg.trajectory_episodes)
        for table in sorted(out.glob("table*.md")):  # the summary: each table as written
            print(f"\n{table.read_text().rstrip()}")
    return check_finished(report, list(found.values()))


@hydra.main(version_base="1.3", config_path=CONFIG_DIR, config_name="reproduce")
def main(cfg: DictConfig) -> None:
    """``python -m disa_iql.reproduce`` / ``disa-reproduce``."""
    overrides = HydraConfig.get().overrides.task
    command = shlex.join(["python", "-m", "disa_iql.reproduce", *overrides])
    try:
        with reported_errors():  # ReproduceError, ConfigError, ...: one line
            reproduce(cfg, command)
    except KeyboardInterrupt:
        raise SystemExit("reproduce: interrupted; finished runs are kept, rerun the same "
                         "command to resume") from None  # fmt: skip
