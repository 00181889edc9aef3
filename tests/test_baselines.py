"""`what=baselines` (the policy head / preprocessing ablation): variants compose, their run
directories, the difference CI, diagnostics, the table and the reading on synthetic runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from disa_iql.study.records import CellRuns, Run
from disa_iql.study.results import Results
from disa_iql.study.specs import baselines
from disa_iql.study.stats import bootstrap_diff
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.runkey import resolved, run_subdir


@pytest.mark.parametrize(
    ("algo", "variant"), [(a, v) for a, vs in baselines.VARIANTS.items() for v in vs]
)
def test_every_variant_composes_and_changes_what_it_says(algo, variant):
    _, overrides, _, _ = variant
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        base = compose("train", overrides=[f"algo={algo}", "experiment=laptop"])
        cfg = compose("train", overrides=[f"algo={algo}", "experiment=laptop", *overrides])
    for override in overrides:
        key, value = override.split("=")
        group, name = key.split(".")
        assert str(getattr(cfg[group][name], "name", cfg[group][name])) == value
        assert cfg[group][name] != base[group][name]  # a real change from the defaults


def test_every_variant_is_a_run_directory_of_its_own():
    """Variants share no run (a variant that composed to another's config would)."""
    for algo, variants in baselines.VARIANTS.items():
        assert variants[0][:2] == ("defaults", ())
        with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
            dirs = [
                run_subdir(
                    resolved(
                        compose(
                            "train", overrides=[f"algo={algo}", "task=ood", "experiment=laptop", *o]
                        )
                    )
                )
                for _, o, _, _ in variants
            ]
        assert len(set(dirs)) == len(dirs) and len({v[0] for v in variants}) == len(variants)


def test_each_variant_differs_from_its_reference_row_by_one_factor():
    for variants in baselines.VARIANTS.values():
        by_label = {v[0]: v for v in variants}
        for label, overrides, _, base in variants[1:]:
            ref = by_label[base]
            assert variants.index(ref) < variants.index(by_label[label])
            extra = set(overrides) - set(ref[1])
            assert set(ref[1]) <= set(overrides) and len(extra) in (1, 2), label
            assert len(extra) == 1 or label == "reward authors, time limit terminal"


def test_bootstrap_diff_by_hand():
    d = bootstrap_diff(np.array([0.5]), np.array([0.2]))
    assert (d.mean, d.low, d.high) == pytest.approx((0.3, 0.3, 0.3))
    d = bootstrap_diff(np.array([1.0, 3.0]), np.array([0.0, 0.0]), samples=20_000)
    assert d.mean == 2.0 and (d.low, d.high) == (1.0, 3.0)  # resampled means of a: 1, 2, 3
    with pytest.raises(ValueError):
        bootstrap_diff(np.array([]), np.array([1.0]))


def _fake_run(path: Path, seed: int, success: float, ess: float) -> Run:
    """A finished run directory with logged weight diagnostics, and its record."""
    path.mkdir(parents=True)
    metrics = {
        "success_rate": success,
        "seen_success_rate": min(1.0, success + 0.1),
        "unseen_success_rate": success - 0.1,
        "average_return": 40 * success,
        "average_steps": 150 - 100 * success,
    }
    rows = [
        {
            "step": s,
            "weight_ess": 0.9 if s < 300 else ess,
            "weight_clipped": 0.0,
            "value_mean": -1.0,
        }
        for s in range(100, 500, 100)
    ]
    (path / "metrics.json").write_text(json.dumps(rows))
    return Run(seed, path, metrics, [], 0.0, {"experiment": {"steps": 100}})


def test_report_of_synthetic_runs(tmp_path, monkeypatch):
    """Defaults at 90 / 80 % and a variant 20 points lower with lower ESS: the table, the
    reading (difference and its CI), the diagnostics (last quarter) and runs.jsonl say so."""
    worse = ("reward minmax", ("preprocess.reward=minmax",), None, "defaults")
    monkeypatch.setattr(baselines, "VARIANTS", {"iql": [("defaults", (), None, ""), worse]})
    cells = {}
    for label, shift, ess in (("defaults", 0.0, 0.8), ("reward minmax", -0.2, 0.1)):
        for task, base in (("in_dist", 0.9), ("ood", 0.8)):
            runs = [
                _fake_run(
                    tmp_path / "runs" / label / task / str(seed), seed, base + shift + noise, ess
                )
                for seed, noise in enumerate((0.0, 0.02))
            ]
            cells[(label, task, "iql")] = CellRuns(label, task, "iql", runs)
    r = Results(None, cells, 2000, tmp_path / "out")
    text = "\n".join(baselines.Baselines().report(r))
    rows = [
        ln for ln in text.splitlines() if ln.startswith("| defaults") or ln.startswith("| reward")
    ]
    assert rows[0].split("|")[2].strip().startswith("91.0 [90.0, 92.0]")
    assert rows[1].split("|")[2].strip().startswith("71.0 [70.0, 72.0]")
    assert "0.8 / 0.8" in rows[0] and "0.1 / 0.1" in rows[1]
    assert (
        "`reward minmax` vs defaults: in_dist -20.0 [-22.0, -18.0] points (CI excludes 0)" in text
    )
    assert (tmp_path / "out" / "figures" / "baselines_iql.png").read_bytes()[:4] == b"\x89PNG"
