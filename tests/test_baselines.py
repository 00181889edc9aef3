"""`what=baselines` (the policy head / preprocessing ablation): variants compose, their run
directories, the difference CI, diagnostics, the table and the reading on synthetic runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from disa_iql.reproduce import baselines
from disa_iql.reproduce.stats import bootstrap_diff
from disa_iql.train.app import CONFIG_DIR


@pytest.mark.parametrize(
    ("algo", "variant"), [(a, v) for a, vs in baselines.VARIANTS.items() for v in vs]
)
def test_every_variant_composes_and_changes_what_it_says(algo, variant):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        base = compose("train", overrides=[f"algo={algo}", "experiment=laptop"])
        cfg = compose("train", overrides=[f"algo={algo}", "experiment=laptop", *variant.overrides])
    for override in variant.overrides:
        key, value = override.split("=")
        group, name = key.split(".")
        assert str(getattr(cfg[group][name], "name", cfg[group][name])) == value
        assert cfg[group][name] != base[group][name]  # a real change from the defaults


def test_variant_slugs_are_unique_and_defaults_share_the_grid_dir(tmp_path):
    for variants in baselines.VARIANTS.values():
        slugs = [v.slug for v in variants]
        assert len(set(slugs)) == len(slugs) and variants[0] is baselines.DEFAULTS
    assert baselines.variant_sweep_dir(tmp_path, baselines.DEFAULTS) == tmp_path
    v = baselines.Variant("x", ("algo.policy_head=tanh_normal", "preprocess.reward=raw"))
    assert baselines.variant_sweep_dir(tmp_path, v) == (
        tmp_path / "baselines" / "policy_head-tanh_normal__reward-raw"
    )


def test_each_variant_differs_from_its_reference_row_by_one_factor():
    for variants in baselines.VARIANTS.values():
        by_label = {v.label: v for v in variants}
        for v in variants[1:]:
            ref = by_label[v.compare_to]
            assert variants.index(ref) < variants.index(v)
            extra = set(v.overrides) - set(ref.overrides)
            assert set(ref.overrides) <= set(v.overrides) and len(extra) in (1, 2), v.label
            assert len(extra) == 1 or v.label == "reward authors, time limit terminal"


def test_bootstrap_diff_by_hand():
    d = bootstrap_diff(np.array([0.5]), np.array([0.2]))
    assert (d.mean, d.low, d.high) == pytest.approx((0.3, 0.3, 0.3))
    d = bootstrap_diff(np.array([1.0, 3.0]), np.array([0.0, 0.0]), samples=20_000)
    assert d.mean == 2.0 and (d.low, d.high) == (1.0, 3.0)  # resampled means of a: 1, 2, 3
    with pytest.raises(ValueError):
        bootstrap_diff(np.array([]), np.array([1.0]))


def _fake_run(path: Path, success: float, ess: float) -> None:
    """A finished run directory with final metrics and logged weight diagnostics."""
    path.mkdir(parents=True)
    metrics = {"success_rate": success, "left_success_rate": min(1.0, success + 0.1),
               "right_success_rate": success - 0.1, "average_return": 40 * success,
               "average_steps": 150 - 100 * success}  # fmt: skip
    (path / "results.json").write_text(json.dumps({"metrics": metrics, "timing": {}}))
    (path / "config.json").write_text(json.dumps({"experiment": {"steps": 100}}))
    rows = [{"step": s, "weight_ess": 0.9 if s < 300 else ess, "weight_clipped": 0.0,
             "value_mean": -1.0} for s in range(100, 500, 100)]  # fmt: skip
    (path / "metrics.json").write_text(json.dumps(rows))


def test_report_of_synthetic_runs(tmp_path, monkeypatch):
    """Defaults at 90 / 80 % and a variant 20 points lower with lower ESS: the table, the
    reading (difference and its CI), the diagnostics (last quarter) and the CSV say so."""
    worse = baselines.Variant("reward minmax", ("preprocess.reward=minmax",))
    monkeypatch.setattr(baselines, "VARIANTS", {"iql": [baselines.DEFAULTS, worse]})
    sweep = tmp_path / "runs"
    for variant, shift, ess in ((baselines.DEFAULTS, 0.0, 0.8), (worse, -0.2, 0.1)):
        for task, base in (("in_dist", 0.9), ("ood", 0.8)):
            for seed, noise in enumerate((0.0, 0.02)):
                run_dir = baselines.variant_sweep_dir(sweep, variant) / task / f"iql_seed{seed}"
                _fake_run(run_dir, base + shift + noise, ess)
    found = baselines.collect_variants(sweep, ["in_dist", "ood"], [0, 1], "count")
    assert [len(c.runs) for vr in found for c in vr.by_task.values()] == [2, 2, 2, 2]
    assert baselines.diagnostics(sweep / "ood" / "iql_seed0")["weight_ess"] == pytest.approx(0.8)
    report = baselines.write_baselines(tmp_path / "out", ["# t", ""], found, 2000, [])
    text = report.read_text()
    rows = [
        ln for ln in text.splitlines() if ln.startswith("| defaults") or ln.startswith("| reward")
    ]
    assert rows[0].split("|")[2].strip().startswith("91.0 [90.0, 92.0]")
    assert rows[1].split("|")[2].strip().startswith("71.0 [70.0, 72.0]")
    assert "0.8 / 0.8" in rows[0] and "0.1 / 0.1" in rows[1]
    assert (
        "`reward minmax` vs defaults: in_dist -20.0 points [-22.0, -18.0] (CI excludes 0)" in text
    )
    assert (tmp_path / "out" / "figures" / "baselines_iql.png").read_bytes()[:4] == b"\x89PNG"
    lines = (tmp_path / "out" / "baselines_runs.csv").read_text().splitlines()
    assert len(lines) == 1 + 8 and lines[0].startswith("algo,variant,overrides,task,seed")
