"""Fixed-seed smoke runs of every algorithm against the metrics recorded before the library's
reorganisation into ``disa_iql/algorithms/`` (issue 11): the move changed no number.

``tests/data/golden_smoke.json`` was written by the code of commit ``a5c6b1d`` (the last one
before the move) with ``python tests/test_golden.py --write tests/data/golden_smoke.json``
(``PYTHONPATH`` at that commit's checkout). On the CPU model that wrote it every logged loss,
alpha, penalty and evaluation metric must be bit-identical; on another CPU model the float
kernels may round differently, so the values are compared to 1e-4 relative there.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import pytest
from hydra import compose, initialize_config_dir

from disa_iql.runinfo import cpu_model

FIXTURE = Path(__file__).resolve().parent / "data" / "golden_smoke.json"
#: (algorithm, penalty or None): every algorithm, and DiSA-IQL with a count, a value-unit, a
#: gradient-based and no penalty
SPECS = [
    ("bc", None),
    ("cql", None),
    ("iql", None),
    ("disa_iql", "count"),
    ("disa_iql", "tv"),
    ("disa_iql", "wasserstein"),
    ("disa_iql", "none"),
]
RUN = [
    "device=cpu",
    "logger=csv",
    "algo.hidden_sizes=[32,32]",
    "experiment=smoke",
    "experiment.progress=false",
    "experiment.steps=60",
    "experiment.batch_size=32",
    "experiment.log_interval=20",
    "experiment.eval_interval=30",
    "experiment.eval_goals=4",
    "experiment.final_eval_goals=8",
    "experiment.eval_max_steps=40",
    "seed=3",
]


def run_specs(dataset: Path, out: Path) -> dict[str, Any]:
    """Train every spec on ``dataset`` (runs under ``out``); their metric rows and results."""
    from disa_iql.train.app import CONFIG_DIR, run

    found = {}
    for algo, penalty in SPECS:
        overrides = [f"task.dataset={dataset}", f"algo={algo}", *RUN]
        if algo == "cql":
            overrides.append("algo.num_random=4")
        if penalty is not None:
            overrides.append(f"penalty={penalty}")
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            cfg = compose("train", overrides=overrides)
        name = f"{algo}_{penalty}" if penalty else algo
        results = run(cfg, out / name)
        rows = json.loads((out / name / "metrics.json").read_text())
        found[name] = {"rows": rows, "metrics": results["metrics"]}
    return found


def _close(a: Any, b: Any, rel: float) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return abs(a - b) <= rel * max(abs(a), abs(b), 1e-6)
    return a == b


@pytest.mark.slow
def test_every_algorithm_reproduces_the_metrics_recorded_before_the_move(tiny_dataset, tmp_path):
    golden = json.loads(FIXTURE.read_text())
    now = run_specs(tiny_dataset, tmp_path)
    assert now.keys() == golden["runs"].keys()
    exact = golden["cpu"] == cpu_model()
    for name, recorded in golden["runs"].items():
        # metrics added since the fixture (the final evaluation's seen_/unseen_) are additions
        assert recorded["metrics"].keys() <= now[name]["metrics"].keys()
        now[name]["metrics"] = {k: now[name]["metrics"][k] for k in recorded["metrics"]}
        if exact:
            assert now[name] == recorded, f"{name}: not bit-identical on {golden['cpu']}"
        else:
            assert _close(now[name], recorded, 1e-4), name


def main() -> None:
    parser = argparse.ArgumentParser(description="write the golden fixture of this test")
    parser.add_argument("--write", type=Path, required=True)
    args = parser.parse_args()
    from data_helpers import make_tiny_dataset

    from disa_iql.runinfo import code_version

    with tempfile.TemporaryDirectory() as tmp:
        dataset = make_tiny_dataset(Path(tmp) / "tiny")
        runs = run_specs(dataset, Path(tmp) / "runs")
    record = {"code_version": code_version(), "cpu": cpu_model(), "runs": runs}
    args.write.write_text(json.dumps(record, indent=1) + "\n")
    print(f"{len(runs)} runs -> {args.write}")


if __name__ == "__main__":
    main()
