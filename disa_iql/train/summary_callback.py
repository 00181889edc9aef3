"""Hydra callback writing one summary table per multirun: ``<sweep dir>/summary.{csv,md}``.

Each job appends a line to ``<sweep dir>/.jobs`` when it ends (in the job's process: joblib
worker, submitit or Ray task): its run directory and, for a job that failed, its error. The
summary is rewritten from that manifest after every job and at the end of the multirun, so it
exists even when jobs fail (Hydra then skips the end of the multirun); a job that failed, or
left no readable ``results.json``, is a ``failed`` row with its error. The start of a multirun
deletes the summary of the sweep before it, so none is ever left beside new results.
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from disa_iql.train.config import ConfigError, seed_run_dirs

MANIFEST = ".jobs"
SUMMARY_FILES = ("summary.csv", "summary.md")
COLUMNS = ("run", "task", "algo", "penalty", "seed", "steps", "status")


def one_line(error: BaseException) -> str:
    """``Type: message`` on one line (a table cell)."""
    return " ".join(f"{type(error).__name__}: {error}".split())


def job_entries(config: DictConfig, job_return: JobReturn, output_dir: Path) -> list[dict]:
    """The manifest lines of one job: one per run directory (a job of stacked seeds,
    ``seeds=[...]``, wrote one per seed), with the job's error when it failed."""
    try:
        run_dirs = seed_run_dirs(output_dir, config.seed, list(config.get("seeds", [])))
    except ConfigError:  # the job failed on its seeds: its output dir is the failed run
        run_dirs = [output_dir]
    error = job_error(job_return)
    if error is None:
        return [{"dir": str(d)} for d in run_dirs]
    identity = {k: OmegaConf.select(config, f"{k}.name") for k in ("task", "algo")}
    return [{"dir": str(d), **identity, "error": one_line(error)} for d in run_dirs]


def job_error(job_return: JobReturn) -> Exception | None:
    """The exception a failed job raised (``return_value`` re-raises it), else ``None``."""
    if job_return.status != JobStatus.FAILED:
        return None
    try:
        _ = job_return.return_value
    except Exception as error:  # any job error is a row of the summary
        return error
    return None


def read_manifest(sweep_dir: Path) -> list[dict]:
    """The manifest's entries, one per run directory (the last entry of a directory wins)."""
    manifest = sweep_dir / MANIFEST
    lines = manifest.read_text().splitlines() if manifest.exists() else []
    entries = {e["dir"]: e for e in map(json.loads, filter(None, lines))}
    return [entries[d] for d in sorted(entries)]


def summary_row(entry: dict) -> dict[str, Any]:
    """One row: identity columns and final metrics of the run's ``results.json``, or a
    ``failed`` row with the job's error (or why its ``results.json`` cannot be read)."""
    job_dir = Path(entry["dir"])
    failed = {
        "run": job_dir.name,
        "task": entry.get("task"),
        "algo": entry.get("algo"),
        "status": "failed",
    }
    if "error" in entry:
        return {**failed, "error": entry["error"]}
    results_file = job_dir / "results.json"
    try:
        results = json.loads(results_file.read_text())
        metrics = dict(results["metrics"])
    except FileNotFoundError:
        return {**failed, "error": f"no {results_file}"}
    except (OSError, ValueError, KeyError, TypeError) as error:
        return {**failed, "error": f"{results_file} unreadable: {one_line(error)}"}
    row = {k: results.get(k) for k in COLUMNS if k != "status"}
    return {**row, "status": "ok", **metrics}


def write_summary(sweep_dir: Path, rows: list[dict[str, Any]]) -> None:
    """``summary.csv`` (every column) and ``summary.md`` (a Markdown table), each replaced
    atomically; ``error`` is the last column."""
    extra = sorted({k for r in rows for k in r} - {*COLUMNS, "error"})
    fields = [*COLUMNS, *extra, *(["error"] if any("error" in r for r in rows) else [])]

    def cell(value: Any) -> str:
        text = f"{value:.4g}" if isinstance(value, float) else "" if value is None else str(value)
        return text.replace("|", "\\|")

    lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    lines += ["| " + " | ".join(cell(r.get(k)) for k in fields) + " |" for r in rows]
    _replace(sweep_dir / "summary.md", "\n".join(lines) + "\n")
    tmp = sweep_dir / ".summary.csv.tmp"
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, sweep_dir / "summary.csv")


def _replace(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary sibling and a rename."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


@contextmanager
def locked_manifest(sweep_dir: Path) -> Iterator[Path]:
    """The manifest path, with an exclusive ``flock`` held on it (jobs end concurrently)."""
    manifest = sweep_dir / MANIFEST
    with manifest.open("a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield manifest


def summarise(sweep_dir: Path) -> list[dict[str, Any]]:
    """Rewrite the summary from the manifest; returns its rows."""
    rows = [summary_row(e) for e in read_manifest(sweep_dir)]
    write_summary(sweep_dir, rows)
    return rows


class SummaryCallback(Callback):
    """Collects the results of a multirun's jobs into one table (no-op for single runs)."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        for name in SUMMARY_FILES:  # the previous sweep's: never left beside this one's runs
            (sweep_dir / name).unlink(missing_ok=True)
        (sweep_dir / MANIFEST).write_text("")

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        hydra_cfg = HydraConfig.get()
        if hydra_cfg.mode != RunMode.MULTIRUN:
            return
        sweep_dir = Path(hydra_cfg.sweep.dir)
        entries = job_entries(config, job_return, Path(hydra_cfg.runtime.output_dir))
        with locked_manifest(sweep_dir) as manifest:
            with manifest.open("a") as f:
                f.write("".join(json.dumps(e) + "\n" for e in entries))
            summarise(sweep_dir)
        if "error" in entries[0]:
            print(
                f"job {hydra_cfg.runtime.output_dir} failed ({entries[0]['error']}); listed "
                f"in {sweep_dir / 'summary.md'}",
                file=sys.stderr,
                flush=True,
            )

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        with locked_manifest(sweep_dir):
            rows = summarise(sweep_dir)
        failed = sum(r["status"] != "ok" for r in rows)
        print(f"multirun summary of {len(rows)} runs ({failed} failed): {sweep_dir / 'summary.md'}")
