"""The Ray launcher (``pip install -e ".[ray]"``, ``make test-ray``): a 2-job smoke multirun of
``python -m disa_iql.train -m ... hydra/launcher=ray_local`` on a local Ray instance."""

from __future__ import annotations

import csv
import time

import pytest
from train_helpers import read_json, tiny_overrides, train_cli

pytest.importorskip("ray")
pytest.importorskip("hydra_plugins.hydra_ray_launcher")

#: a lighter local Ray: no dashboard, two CPUs
RAY_INIT = [
    "+hydra.launcher.ray.init.include_dashboard=false",
    "+hydra.launcher.ray.init.num_cpus=2",
]


def test_ray_local_multirun_runs_two_jobs(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        *tiny_overrides(tiny_dataset, "experiment.steps=50", algo="bc"),
        "seed=0,1",
        "hydra/launcher=ray_local",
        *RAY_INIT,
        f"hydra.sweep.dir={sweep}",
    ]
    start = time.perf_counter()
    proc = train_cli(args, tmp_path)
    output = proc.communicate(timeout=900)[0]
    print(f"ray_local multirun of 2 jobs: {time.perf_counter() - start:.1f} s wall")
    assert proc.returncode == 0, output
    for seed in (0, 1):
        results = read_json(sweep / "in_dist" / f"bc_seed{seed}" / "results.json")
        assert (results["algo"], results["seed"], results["steps"]) == ("bc", seed, 50), output
        assert 0 <= results["metrics"]["success_rate"] <= 1
    with (sweep / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["seed"], r["status"]) for r in rows) == [("0", "ok"), ("1", "ok")], output
