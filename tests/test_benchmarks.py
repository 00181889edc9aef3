"""The benchmark scripts' own logic: the grid projection's schedule and a stacking smoke run."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

from bench_grid import schedule  # noqa: E402


def test_schedule_runs_longest_first_on_the_free_worker():
    assert schedule([10, 1, 1, 1, 1], 2) == 10  # the long job on one worker, the rest beside
    assert schedule([3, 3, 2, 2, 2], 2) == 7  # LPT: (3, 2, 2) and (3, 2)
    assert schedule([5, 4], 1) == 9
    assert schedule([], 3) == 0


@pytest.mark.slow  # a benchmark script end to end
def test_bench_stacking_prints_every_row():
    out = subprocess.run(
        [sys.executable, str(BENCH / "bench_stacking.py"), "--steps", "2", "--repeats", "1"],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    rows = [line for line in out.splitlines() if line.startswith("| fp32") or "bf16" in line]
    assert len([r for r in rows if r.startswith("|")]) == 4 and "| fp32 | 1 |" in out


@pytest.mark.slow  # a benchmark script end to end
def test_bench_stacked_training_prints_every_row():
    args = ["--seeds", "2", "--steps", "2", "--repeats", "1", "--algos", "IQL"]
    out = subprocess.run(
        [sys.executable, str(BENCH / "bench_stacked_training.py"), *args],
        capture_output=True,
        text=True,
        check=True,
        timeout=300,
    ).stdout
    rows = [line for line in out.splitlines() if line.startswith("| IQL |")]
    assert len(rows) == 4 and "| IQL | fp32 | 2 x 1 (one per run) |" in out
    assert "| IQL | fp32 | 2 stacked |" in out and rows[0].endswith("| 1.00x |")
