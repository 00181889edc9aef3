"""Fault injection on the command lines (issue 27): multirun summaries of failed sweeps, the
reproduction's child processes on signals, dataset generation on a full disk, and user errors
that must be one line."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import hydra
import pytest
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

REPO = Path(__file__).resolve().parents[1]

# -- 3: multirun summaries -------------------------------------------------------------------

SWEEP_CONFIG = """
seed: 0
fail: false
task: {name: in_dist}
algo: {name: bc}
hydra:
  sweep: {dir: sweep, subdir: "job${hydra.job.num}_seed${seed}"}
  callbacks:
    summary: {_target_: disa_iql.train.summary_callback.SummaryCallback}
"""


def _job(cfg: DictConfig) -> None:
    """A job with the training app's summary callback: fails on ``fail=true``."""
    if cfg.fail:
        raise ValueError("no dataset at /nowhere | fix the path")
    out = Path(HydraConfig.get().runtime.output_dir)
    results = {"run": out.name, "seed": cfg.seed, "metrics": {"success_rate": 0.5}}
    (out / "results.json").write_text(json.dumps(results))


def _sweep(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *overrides: str) -> None:
    """A real Hydra multirun (basic launcher) of :func:`_job`, in this process; a failed job
    ends it with ``SystemExit`` as on the command line."""
    (tmp_path / "sweep.yaml").write_text(SWEEP_CONFIG)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["sweep", "-m", *overrides])
    app = hydra.main(version_base="1.3", config_path=str(tmp_path), config_name="sweep")(_job)
    with pytest.raises(SystemExit):
        app()


def _summary_rows(sweep: Path) -> list[dict[str, str]]:
    with (sweep / "summary.csv").open() as f:
        return list(csv.DictReader(f))


def test_a_multirun_with_a_failed_job_lists_it_with_its_error(tmp_path, monkeypatch, capsys):
    _sweep(tmp_path, monkeypatch, "fail=false,true")
    rows = _summary_rows(tmp_path / "sweep")
    assert [(r["run"], r["status"]) for r in rows] == [
        ("job0_seed0", "ok"),
        ("job1_seed0", "failed"),
    ]
    assert rows[1]["error"] == "ValueError: no dataset at /nowhere | fix the path"
    assert rows[1]["task"] == "in_dist" and rows[0]["success_rate"] == "0.5"
    markdown = (tmp_path / "sweep" / "summary.md").read_text()
    assert markdown.splitlines()[-1].startswith("| job1_seed0 | in_dist | bc |")
    assert markdown.endswith(
        "| failed |  | ValueError: no dataset at /nowhere \\| fix the path |\n"
    )
    assert "job1_seed0 failed (ValueError: no dataset" in capsys.readouterr().err


def test_a_sweep_whose_jobs_all_fail_replaces_the_previous_summary(tmp_path, monkeypatch):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "summary.md").write_text("| run | status |\n|---|---|\n| job0_seed0 | ok |\n")
    (sweep / "summary.csv").write_text("run,status\njob0_seed0,ok\n")
    _sweep(tmp_path, monkeypatch, "fail=true", "seed=0,1")
    rows = _summary_rows(sweep)
    assert [(r["run"], r["status"]) for r in rows] == [
        ("job0_seed0", "failed"),
        ("job1_seed1", "failed"),
    ]
    assert "| ok |" not in (sweep / "summary.md").read_text()
