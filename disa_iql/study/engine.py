"""A study from its config to its report: options, datasets, the study's own step, the
missing runs trained, the finished ones collected, the report rendered."""

from __future__ import annotations

import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from disa_iql.study.launch import SHIPPED_CHECKPOINT, StudyError, emulated_bf16, ensure_datasets
from disa_iql.study.registry import study_spec
from disa_iql.study.render import write_report
from disa_iql.study.results import Results
from disa_iql.study.runner import collect, dry_run, grid, missing, subdirs, train
from disa_iql.study.spec import Context


def options(cfg: DictConfig, overrides: list[str]) -> DictConfig:
    """The study's options: its schema's defaults and config, then the profile's entry for it
    (``profile.studies.<name>``), then the command line's ``study.*`` overrides."""
    opts = cfg.study
    own = (cfg.profile.get("studies") or {}).get(opts.study)
    line = [o.removeprefix("study.") for o in overrides if o.startswith("study.")]
    return OmegaConf.merge(opts, own or {}, OmegaConf.from_dotlist(line)) if own else opts


def context(cfg: DictConfig, opts: DictConfig, command: str) -> Context:
    profile = cfg.profile
    runs_dir = str(Path(cfg.runs_dir).resolve())
    stores = [runs_dir, *(str(Path(s).resolve()) for s in cfg.read_runs if Path(s).is_dir())]
    return Context(
        opts,
        profile,
        list(opts.tasks or profile.tasks),
        list(opts.algos or profile.algos),
        list(opts.seeds or profile.seeds),
        runs_dir,
        list(dict.fromkeys(stores)),
        cfg.report_only or cfg.dry_run,
        command,
    )


def run_study(cfg: DictConfig, command: str, overrides: list[str]) -> Path | None:
    """Train what the study ``cfg.study`` lacks (unless ``report_only``) and write its report
    ``<profile.results_dir>/<name>/REPORT.md``; ``dry_run``: print the plan, write nothing.
    A ``StudyError`` when no run is finished (nothing written) or some are missing (after
    the report of the finished ones)."""
    t0 = time.perf_counter()
    opts = options(cfg, overrides)
    study = study_spec(opts.study)
    ctx = context(cfg, opts, command)
    checkpoint = Path(cfg.behavior_checkpoint or SHIPPED_CHECKPOINT).resolve()
    if not ctx.report_only:
        ensure_datasets(ctx.profile, checkpoint, ctx.tasks)
    study.prepare(ctx)
    cells = grid(study.arms(ctx), ctx)
    where = subdirs(ctx, cells)
    if cfg.dry_run:
        print(dry_run(ctx, cells, where, collect(ctx, cells, where), cfg.n_jobs))
        return None
    if todo := [] if ctx.report_only else missing(ctx, cells, where):
        if slow := emulated_bf16(ctx.profile, list(dict.fromkeys(c.algo for c, _, _ in todo))):
            print(
                f"warning: {', '.join(slow)} ask for bf16 matmuls and this CPU emulates them "
                "(no AMX or AVX512-BF16): 1-2x longer than fp32 (BENCHMARKS.md); for fp32 "
                "add '+profile.algo_overrides.<algo>=[\"algo.precision=fp32\"]'",
                flush=True,
            )
        ensure_datasets(ctx.profile, checkpoint, list(dict.fromkeys(c.task for c, _, _ in todo)))
        train(ctx, todo, cfg.launcher, cfg.n_jobs)
    found = collect(ctx, cells, where)
    if not any(c.runs for c in found.values()):
        raise StudyError(
            f"no finished run of this study under {', '.join(ctx.stores)}: no report written "
            "(the reports already there are kept); check runs_dir and profile, or run without "
            "report_only=true to train"
        )
    out = Path(ctx.profile.results_dir).resolve() / opts.name
    out.mkdir(parents=True, exist_ok=True)
    r = Results(ctx, found, cfg.bootstrap_samples, out)
    report = write_report(study.title, study.report(r), r, out, time.perf_counter() - t0)
    body = report.read_text().split("\n## ", 1)[-1].split("\n## Notes (hand-written")[0]
    summary = ("## " + body).splitlines()  # the summary: headings, tables, readings
    print("\n" + "\n".join(ln for ln in summary if ln.startswith(("#", "|", "- ", "Reading"))))
    print(f"report: {report}")
    if lacking := [c for c in found.values() if c.missing]:
        raise StudyError(
            f"{len(lacking)} cells lack finished runs (marked 'missing', or with their "
            f"finished seeds as '(n of m seeds)', in {report}); rerun the same command to "
            "resume them"
        )
    return report
