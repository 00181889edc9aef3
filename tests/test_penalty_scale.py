"""The penalty-scale study: the calibration against a hand computation on a real dataset, the
calibrated alpha_0 of every point, its overrides composed for real, and the study end to end
on the smoke profile (calibration, training, table, figure)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_reproduce import _reproduce
from train_helpers import TINY_RUN

from disa_iql.data import open_dataset
from disa_iql.reproduce.collect import Cell, CellRuns, Run
from disa_iql.reproduce.penalty_scale import (
    PointRuns,
    ScalePoint,
    penalty_course,
    reading,
    scale_points,
    scale_table,
)
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.calibrate import mean_penalties, penalty_config
from disa_iql.train.checkpoint import RunMeta, build_algorithm
from disa_iql.train.seed_run import make_buffer


def test_calibration_is_the_batch_mean_penalty_at_step_0(tiny_dataset):
    overrides = [f"task.dataset={tiny_dataset}", *TINY_RUN]
    means = mean_penalties(overrides, ["count", "count_log1p", "tv"], batches=3)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["algo=disa_iql", *overrides])
    ds = open_dataset(tiny_dataset)
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    config["algo"]["penalty"] = penalty_config("count", 1.0)
    torch.manual_seed(cfg.seed)
    algo = build_algorithm(RunMeta.from_dataset(config, ds), torch.device("cpu"))
    buffer, _ = make_buffer(ds, algo, cfg, torch.device("cpu"),
                            torch.Generator().manual_seed(cfg.seed))  # fmt: skip
    by_hand = []
    for _ in range(3):
        n = buffer.sample()["visit_count"].clamp_min(1)
        by_hand.append(float((n.log() / n).mean()))
    assert means["count"] == pytest.approx(sum(by_hand) / 3, rel=1e-6)
    assert means["count_log1p"] > means["count"] > 0 and means["tv"] > 0


def test_points_put_every_kind_on_the_count_scale():
    means = {"count": 0.16, "tv": 0.016, "count_log1p": 0.22}
    points = scale_points(["count", "count_log1p", "tv"], [0.1, 3.0], means)
    alphas = {(p.kind, p.nominal): p.alpha_0 for p in points}
    assert alphas == {("count", 0.1): 0.1, ("count", 3.0): 3.0, ("count_log1p", 0.1): 0.1,
                      ("count_log1p", 3.0): 3.0, ("tv", 0.1): 1.0, ("tv", 3.0): 30.0}  # fmt: skip
    with pytest.raises(ValueError, match="unknown \\['hellinger'\\]"):
        scale_points(["hellinger"], [1.0], means)
    log1p = ScalePoint("count_log1p", 0.3, 0.3)
    assert log1p.overrides() == ("algo.penalty.log1p=true", "algo.penalty.alpha_0=0.3")
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["algo=disa_iql", f"penalty={log1p.penalty}",
                                          *log1p.overrides()])  # fmt: skip
    assert (cfg.algo.penalty.log1p, cfg.algo.penalty.alpha_0) == (True, 0.3)
    assert ScalePoint("count", 0.1, 0.1).is_default() and not log1p.is_default()
    assert not ScalePoint("tv", 0.1, 0.97).is_default() and ScalePoint("tv", 1, 1.0).is_default()


@pytest.mark.slow  # about a minute; the attribution smoke study runs by default
def test_smoke_penalty_scale_study_end_to_end(tmp_path):
    study = ("what=ablation", "profile.ablation_penalties=[count]",
             "profile.ablation_scales=[0.1,1]", "profile.scale_penalties=[count,tv]")  # fmt: skip
    output = _reproduce(tmp_path, *study)
    results = tmp_path / "results"
    ablation = (results / "ABLATION.md").read_text()
    section = ablation[ablation.index("## Penalty scale") :]
    assert "missing" not in section
    sweep = tmp_path / "runs" / "smoke"
    means = json.loads((sweep / "penalty_scale" / "calibration.json").read_text())
    means = means["mean_penalty_at_alpha_1"]
    tv_alpha = float(f"{means['count'] / means['tv']:.4g}")
    assert f"| tv | 1 | {tv_alpha:.4g} |" in section
    config = json.loads((sweep / "penalty_scale" / "tv-1" / "ood" / "disa_iql_tv_seed0"
                         / "config.json").read_text())  # fmt: skip
    assert config["algo"]["penalty"]["alpha_0"] == tv_alpha
    assert re.search(r"\| IQL \(reference\) \| - \| - \| \d", section)
    assert (results / "figures" / "penalty_scale.png").read_bytes()[:4] == b"\x89PNG"
    assert len((results / "penalty_scale_runs.csv").read_text().splitlines()) == 1 + 4
    assert "disa_iql.train.calibrate" in output


def _runs(rates: list[float], missing: list[int] = ()) -> CellRuns:
    runs = [Run(k, Path("."), {"success_rate": r, "right_success_rate": r}, [], 0.0, {})
            for k, r in enumerate(rates)]  # fmt: skip
    return CellRuns(Cell("ood", "disa_iql", "count"), runs, list(missing))


def test_partial_points_show_their_seeds_and_stay_out_of_the_reading():
    reference = _runs([0.90, 0.91, 0.92])
    found = [PointRuns(ScalePoint("count", 0.1, 0.1), _runs([0.95, 0.96, 0.97])),
             PointRuns(ScalePoint("count", 0.3, 0.3), _runs([0.99], missing=[1, 2]))]  # fmt: skip
    table = scale_table(found, reference, "IQL", 1000)
    assert table[2].startswith("| IQL (reference) | - | - | 3 of 3 | 91.0 [")
    assert "| count | 0.3 | 0.3 | 1 of 3 | 99.0 | 99.0 | - |" in table[4]  # one seed: no CI
    (line,) = reading(found, reference, "IQL", 1000)
    # the best complete point is 0.1 (+5 points, resolved); the 1-seed 0.3 point is not read
    assert (
        line.startswith("`count`: best mean at scale 0.1, +5.0 [") and "above IQL at 0.1," in line
    )


def test_the_penalty_course_is_the_median_first_and_peak_logged_penalty(tmp_path):
    runs = []
    for k, values in enumerate([[0.01, 2.0, 0.5], [0.03, 4.0, 0.0], [0.02, 9.0, 1.0]]):
        run_dir = tmp_path / f"seed{k}"
        run_dir.mkdir()
        rows = [{"step": 100 * (i + 1), "penalty": v, "loss_actor": 1.0} for i, v in
                enumerate(values)] + [{"step": 400, "eval_success_rate": 0.5}]  # fmt: skip
        (run_dir / "metrics.json").write_text(json.dumps(rows))
        runs.append(Run(k, run_dir, {"success_rate": 0.9, "right_success_rate": 0.8}, [], 0, {}))
    cell = CellRuns(Cell("ood", "disa_iql", "kl"), runs)
    assert penalty_course(cell) == "0.02 -> 4"
    assert penalty_course(_runs([0.9])) == "-"  # no metrics.json: nothing logged
    table = scale_table([PointRuns(ScalePoint("kl", 0.1, 2.5), cell)], _runs([0.9]), "IQL", 100)
    assert table[0].endswith("| P: first log -> peak (median) |")
    assert table[3].endswith("| 0.02 -> 4 |") and table[2].endswith("| - |")
