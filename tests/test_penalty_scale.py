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
from disa_iql.study.launch import StudyError
from disa_iql.study.records import CellRuns, Run
from disa_iql.study.results import Results
from disa_iql.study.spec import Context
from disa_iql.study.specs.ablation import Ablation, penalty_course, point_arm, scale_points
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.calibrate import mean_penalties, penalty_config
from disa_iql.train.checkpoint import RunMeta, build_algorithm
from disa_iql.train.runkey import resolved, run_subdir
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
    buffer, _ = make_buffer(
        ds, algo, cfg, torch.device("cpu"), torch.Generator().manual_seed(cfg.seed)
    )
    by_hand = []
    for _ in range(3):
        n = buffer.sample()["visit_count"].clamp_min(1)
        by_hand.append(float((n.log() / n).mean()))
    assert means["count"] == pytest.approx(sum(by_hand) / 3, rel=1e-6)
    assert means["count_log1p"] > means["count"] > 0 and means["tv"] > 0


def _subdir(*overrides: str) -> str:
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["algo=disa_iql", "task=ood", *overrides])
    return run_subdir(resolved(cfg))


def test_points_put_every_kind_on_the_count_scale():
    means = {"count": 0.16, "tv": 0.016, "count_log1p": 0.22}
    points = scale_points(["count", "count_log1p", "tv"], [0.1, 3.0], means)
    alphas = {(k, s): a for k, s, a in points}
    assert alphas == {
        ("count", 0.1): 0.1,
        ("count", 3.0): 3.0,
        ("count_log1p", 0.1): 0.1,
        ("count_log1p", 3.0): 3.0,
        ("tv", 0.1): 1.0,
        ("tv", 3.0): 30.0,
    }
    with pytest.raises(StudyError, match="unknown \\['hellinger'\\]"):
        scale_points(["hellinger"], [1.0], means)
    log1p = point_arm("count_log1p", 0.3, 0.3)
    assert log1p.overrides == (
        "penalty=count",
        "algo.penalty.log1p=true",
        "algo.penalty.alpha_0=0.3",
    )
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["algo=disa_iql", *log1p.overrides])
    assert (cfg.algo.penalty.log1p, cfg.algo.penalty.alpha_0) == (True, 0.3)
    # a point at its penalty's defaults is the ablation's own run; the others are not
    assert _subdir(*point_arm("count", 0.1, 0.1).overrides) == _subdir("penalty=count")
    assert _subdir(*point_arm("tv", 1, 1.0).overrides) == _subdir("penalty=tv")
    assert _subdir(*log1p.overrides) != _subdir("penalty=count")
    assert _subdir(*point_arm("tv", 0.1, 0.97).overrides) != _subdir("penalty=tv")


@pytest.mark.slow  # about a minute; the attribution smoke study runs by default
def test_smoke_penalty_scale_study_end_to_end(tmp_path):
    study = (
        "study=ablation",
        "study.penalties=[count]",
        "study.scales=[0.1,1]",
        "study.scale_penalties=[count,tv]",
    )
    output = _reproduce(tmp_path, *study)
    results = tmp_path / "results" / "ablation"
    ablation = (results / "REPORT.md").read_text()
    section = ablation[ablation.index("## Penalty scale") :]
    assert "missing" not in section
    (calibration,) = (tmp_path / "runs" / "calibration").rglob("disa_iql_count-*.json")
    means = json.loads(calibration.read_text())["mean_penalty_at_alpha_1"]
    tv_alpha = float(f"{means['count'] / means['tv']:.4g}")
    assert f"| tv | 1 | {tv_alpha:.4g} |" in section
    runs = [json.loads(ln) for ln in (results / "runs.jsonl").read_text().splitlines()]
    (tv,) = [r for r in runs if r["arm"] == "tv 1"]
    config = json.loads((tmp_path / tv["run"] / "config.json").read_text())
    assert config["algo"]["penalty"]["alpha_0"] == tv_alpha
    # count at 0.1 is the ablation's count run: one run directory for both cells
    assert {r["run"] for r in runs if r["arm"] in ("count", "count 0.1")} == {
        next(r["run"] for r in runs if r["arm"] == "count")
    }
    assert re.search(r"\| IQL \(reference\) \| - \| - \| \d", section)
    assert (results / "figures" / "penalty_scale.png").read_bytes()[:4] == b"\x89PNG"
    assert len(runs) == 1 + 1 + 4 and "disa_iql.train.calibrate" in output


def _runs(rates: list[float], missing: list[int] = (), arm: str = "x") -> CellRuns:
    runs = [
        Run(k, Path(arm, str(k)), {"success_rate": r, "unseen_success_rate": r}, [], 0.0, {})
        for k, r in enumerate(rates)
    ]
    return CellRuns(arm, "ood", "disa_iql", runs, list(missing))


def _section(cells: dict[str, CellRuns], points: list[tuple], tmp_path: Path) -> list[str]:
    """The penalty-scale section of ``cells`` (``reference``: IQL's, the others by arm)."""
    options = OmegaConf.create({"algo": "disa_iql", "reference": "iql"})
    calibration = {
        "mean_penalty_at_alpha_1": {"count": 0.16},
        "batches": 2,
        "wall_s": 1.0,
        "machine": "m",
        "code_version": "v",
    }
    ctx = Context(
        options,
        {},
        ["ood"],
        ["disa_iql"],
        [0, 1, 2],
        "",
        [],
        data={"points": points, "calibration": calibration},
    )
    found = {(a, "ood", "iql" if a == "reference" else "disa_iql"): c for a, c in cells.items()}
    lines = Ablation().scale_section(Results(ctx, found, 1000, tmp_path))
    return [ln for ln in lines if ln.startswith(("|", "- "))]


def test_partial_points_show_their_seeds_and_stay_out_of_the_reading(tmp_path):
    cells = {
        "reference": _runs([0.90, 0.91, 0.92], arm="reference"),
        "count 0.1": _runs([0.95, 0.96, 0.97], arm="a"),
        "count 0.3": _runs([0.99], missing=[1, 2], arm="b"),
    }
    lines = _section(cells, [("count", 0.1, 0.1), ("count", 0.3, 0.3)], tmp_path)
    assert lines[2].startswith("| IQL (reference) | - | - | 3 of 3 | 91.0 [")
    assert "| count | 0.3 | 0.3 | 1 of 3 | 99.0 | 99.0 | - |" in lines[4]  # one seed: no CI
    (line,) = lines[5:]
    # the best complete point is 0.1 (+5 points, resolved); the 1-seed 0.3 point is not read
    assert (
        line.startswith("- `count`: best mean at scale 0.1, +5.0 [") and "above IQL at 0.1," in line
    )


def test_the_penalty_course_is_the_median_first_and_peak_logged_penalty(tmp_path):
    runs = []
    for k, values in enumerate([[0.01, 2.0, 0.5], [0.03, 4.0, 0.0], [0.02, 9.0, 1.0]]):
        run_dir = tmp_path / f"seed{k}"
        run_dir.mkdir()
        rows = [
            {"step": 100 * (i + 1), "penalty": v, "loss_actor": 1.0} for i, v in enumerate(values)
        ] + [{"step": 400, "eval_success_rate": 0.5}]
        (run_dir / "metrics.json").write_text(json.dumps(rows))
        runs.append(Run(k, run_dir, {"success_rate": 0.9, "unseen_success_rate": 0.8}, [], 0, {}))
    cell = CellRuns("kl 0.1", "ood", "disa_iql", runs)
    assert penalty_course(cell) == "0.02 -> 4"
    assert penalty_course(_runs([0.9])) == "-"  # no metrics.json: nothing logged
    lines = _section(
        {"reference": _runs([0.9], arm="reference"), "kl 0.1": cell}, [("kl", 0.1, 2.5)], tmp_path
    )
    assert lines[0].endswith("| P: first log -> peak (median) |")
    assert lines[3].endswith("| 0.02 -> 4 |") and lines[2].endswith("| - |")
