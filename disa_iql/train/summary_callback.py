"""Hydra callback writing one summary table per multirun: ``<sweep dir>/summary.{csv,md}``.

Each job appends its output directory to ``<sweep dir>/.jobs`` when it ends (in the job's
process: joblib worker, submitit or Ray task); at the end of the multirun the callback reads
each listed ``results.json`` (jobs that failed have none and are listed as failed).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn
from hydra.experimental.callback import Callback
from hydra.types import RunMode
from omegaconf import DictConfig

from disa_iql.train.config import ConfigError, seed_run_dirs

MANIFEST = ".jobs"
COLUMNS = ("run", "task", "algo", "penalty", "seed", "steps", "status")


def summary_rows(job_dirs: list[Path]) -> list[dict[str, Any]]:
    """One row per job: identity columns and the final metrics of its ``results.json``."""
    rows = []
    for job_dir in job_dirs:
        results_file = job_dir / "results.json"
        if not results_file.exists():
            rows.append({"run": job_dir.name, "status": "failed"})
            continue
        results = json.loads(results_file.read_text())
        row = {k: results.get(k) for k in COLUMNS if k != "status"}
        rows.append({**row, "status": "ok", **results["metrics"]})
    return rows


def write_summary(sweep_dir: Path, rows: list[dict[str, Any]]) -> None:
    """``summary.csv`` (every column) and ``summary.md`` (a Markdown table)."""
    fields = list(COLUMNS) + sorted({k for r in rows for k in r} - set(COLUMNS))
    with (sweep_dir / "summary.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)

    def cell(value: Any) -> str:
        return f"{value:.4g}" if isinstance(value, float) else "" if value is None else str(value)

    lines = ["| " + " | ".join(fields) + " |", "|" + "---|" * len(fields)]
    lines += ["| " + " | ".join(cell(r.get(k)) for k in fields) + " |" for r in rows]
    (sweep_dir / "summary.md").write_text("\n".join(lines) + "\n")


class SummaryCallback(Callback):
    """Collects the results of a multirun's jobs into one table (no-op for single runs)."""

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        sweep_dir.mkdir(parents=True, exist_ok=True)
        (sweep_dir / MANIFEST).write_text("")

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        hydra_cfg = HydraConfig.get()
        if hydra_cfg.mode != RunMode.MULTIRUN:
            return
        output_dir = Path(hydra_cfg.runtime.output_dir)
        try:  # a job of stacked seeds (seeds=[...]) wrote one run directory per seed
            run_dirs = seed_run_dirs(output_dir, config.seed, list(config.get("seeds", [])))
        except ConfigError:  # the job failed on its seeds; it is listed as failed
            run_dirs = [output_dir]
        with (Path(hydra_cfg.sweep.dir) / MANIFEST).open("a") as f:
            f.write("".join(f"{d}\n" for d in run_dirs))  # one short append: atomic on POSIX

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        manifest = sweep_dir / MANIFEST
        listed = manifest.read_text().splitlines() if manifest.exists() else []
        job_dirs = sorted({Path(p) for p in listed if p})
        rows = summary_rows(job_dirs)
        write_summary(sweep_dir, rows)
        failed = sum(r["status"] != "ok" for r in rows)
        print(f"multirun summary of {len(rows)} runs ({failed} failed): {sweep_dir / 'summary.md'}")
