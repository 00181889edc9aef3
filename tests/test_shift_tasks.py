"""The harder shifts beside ``ood`` (issue 12): a quarter-annulus and a radial-split task."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
import torch
from data_helpers import make_tiny_dataset
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from test_reproduce import _reproduce

from disa_iql.data import open_dataset
from disa_iql.errors import ConfigError
from disa_iql.evaluate import evaluate_policy, evaluation_goals
from disa_iql.study.records import CellRuns, Run, seen_unseen
from disa_iql.study.results import Results
from disa_iql.study.spec import Context
from disa_iql.study.specs.shifts import Shifts
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.config import check_dataset_matches
from envs.controllers import ScriptedController
from envs.factory import make_env
from envs.goals import GOAL_REGIONS, goal_sector, in_goal_region, sample_goals


def _angles_radii(goals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    angle = torch.atan2(goals[:, 1], goals[:, 0]).remainder(2 * math.pi)
    return angle, goals.norm(dim=-1)


@pytest.mark.parametrize(
    ("region", "radii", "sector"), [("quarter", (0.3, 0.8), 1), ("full", (0.3, 0.55), None)]
)
def test_shift_datasets_hold_goals_only_in_their_region(tmp_path, region, radii, sector):
    path = make_tiny_dataset(tmp_path / "ds", goal_region=region, radius_range=radii)
    ds = open_dataset(path)
    angle, radius = _angles_radii(ds.data["goal"].double())
    assert radius.min() >= radii[0] - 1e-6 and radius.max() <= radii[1] + 1e-6
    if sector is not None:
        assert (goal_sector(ds.data["goal"]) == sector).all()
        assert angle.min() >= math.pi / 2 - 1e-6 and angle.max() <= math.pi + 1e-6
    meta = json.loads((path / "metadata.json").read_text())
    assert meta["env"]["goal_region"] == region and meta["env"]["radius_range"] == list(radii)


def _task(name: str, dataset: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("train", overrides=[f"task={name}", f"task.dataset={dataset}"])


def test_shift_tasks_compose_and_check_their_datasets(tmp_path):
    radial = _task("radial", str(tmp_path / "radial"))
    assert list(radial.task.radius_range) == [0.3, 0.55]
    assert list(radial.task.eval_radius_range) == [0.55, 0.8]
    quarter = _task("quarter", str(tmp_path / "quarter"))
    assert quarter.task.goal_region == "quarter" and quarter.task.per_sector
    inner = make_tiny_dataset(tmp_path / "radial", radius_range=(0.3, 0.55))
    check_dataset_matches(radial, json.loads((inner / "metadata.json").read_text()))
    full = make_tiny_dataset(tmp_path / "full")
    with pytest.raises(ConfigError, match=r"radius_range=\[0.3, 0.55\].*set task.radius_range"):
        check_dataset_matches(radial, json.loads((full / "metadata.json").read_text()))


def test_evaluation_on_the_outer_ring_and_per_sector():
    goals = evaluation_goals(64, radius_range=(0.55, 0.8))
    assert goals.norm(dim=-1).min() >= 0.55 - 1e-6
    env = make_env({}, 1)

    def policy(td):
        return ScriptedController(env)(td)

    result = evaluate_policy(policy, n_goals=16, max_steps=10, per_sector=True)
    counts = [int((goal_sector(result.episodes.goals) == k).sum()) for k in range(4)]
    assert sum(counts) == 16
    for k in range(4):
        assert (f"sector{k}_success_rate" in result.metrics) == (counts[k] > 0)


@pytest.mark.parametrize("region", ["full", "left", "right", "quarter"])
def test_in_goal_region_is_the_support_of_the_sampler(region):
    inside = sample_goals(4000, region, (0.3, 0.55), generator=torch.Generator().manual_seed(0))
    assert in_goal_region(inside, region, (0.3, 0.55)).all()
    everywhere = sample_goals(4000, generator=torch.Generator().manual_seed(1))
    angle, radius = _angles_radii(everywhere.double())
    start, width = GOAL_REGIONS[region]
    expected = ((angle - start).remainder(2 * math.pi) < width) | (width >= 2 * math.pi)
    expected &= radius <= 0.55
    assert torch.equal(in_goal_region(everywhere, region, (0.3, 0.55)), expected)


def test_final_evaluation_splits_seen_and_unseen_goals():
    env = make_env({}, 1)

    def policy(td):
        return ScriptedController(env)(td)

    result = evaluate_policy(policy, n_goals=24, max_steps=10, seen=("quarter", (0.3, 0.8)))
    seen = in_goal_region(result.episodes.goals, "quarter")
    assert 0 < int(seen.sum()) < 24
    m = result.metrics
    expected = result.episodes.success[seen].float().mean().item()
    assert m["seen_success_rate"] == pytest.approx(expected)
    n_seen = int(seen.sum())
    total = m["seen_average_steps"] * n_seen + m["unseen_average_steps"] * (24 - n_seen)
    assert total / 24 == pytest.approx(m["average_steps"])
    outer = evaluate_policy(
        policy, n_goals=8, max_steps=5, radius_range=(0.55, 0.8), seen=("full", (0.3, 0.55))
    )
    assert "seen_success_rate" not in outer.metrics and "unseen_success_rate" in outer.metrics


def test_seen_unseen_from_the_metrics_and_for_runs_from_before_them():
    quarter = {"goal_region": "quarter", "radius_range": [0.3, 0.8]}
    new = {"success_rate": 0.7, "seen_success_rate": 0.9, "unseen_success_rate": 0.6}
    assert seen_unseen(new, quarter) == new
    ood = {"goal_region": "left", "radius_range": [0.3, 0.8]}
    old_ood = {
        "success_rate": 0.9,
        "left_success_rate": 0.95,
        "right_success_rate": 0.85,
        "left_average_steps": 40.0,
    }
    assert seen_unseen(old_ood, ood) == {
        "success_rate": 0.9,
        "seen_success_rate": 0.95,
        "unseen_success_rate": 0.85,
        "seen_average_steps": 40.0,
    }
    full = {"goal_region": "full", "radius_range": [0.3, 0.8]}
    assert seen_unseen({"success_rate": 0.99}, full) == {
        "success_rate": 0.99,
        "seen_success_rate": 0.99,
    }
    radial = {"goal_region": "full", "radius_range": [0.3, 0.55]}
    both = {"success_rate": 0.4, "unseen_success_rate": 0.4, "left_success_rate": 0.3}
    assert seen_unseen(both, radial) == {"success_rate": 0.4, "unseen_success_rate": 0.4}


def _cell(algo: str, successes: list[float], missing: list[int] = (), **sectors) -> CellRuns:
    runs = []
    for k, rate in enumerate(successes):
        extra = {name: values[k] for name, values in sectors.items()}
        metrics = {"success_rate": rate, "seen_success_rate": 1.0, "unseen_success_rate": rate}
        runs.append(Run(k, Path(algo, str(k)), {**metrics, **extra}, [], 0.0, {}))
    return CellRuns("defaults", "quarter", algo, runs, list(missing))


def _report(cells: list[CellRuns], tmp_path: Path) -> list[str]:
    ctx = Context(OmegaConf.create({"reference": "iql"}), {}, ["quarter"], [], [0, 1], "", [])
    r = Results(ctx, {(c.arm, c.task, c.algo): c for c in cells}, 1000, tmp_path)
    return Shifts().report(r)


def test_sector_and_difference_tables_by_hand(tmp_path):
    sectors = {f"sector{k}_success_rate": [0.1 * k, 0.1 * k + 0.2] for k in range(4)}
    lines = _report([_cell("iql", [0.5, 0.6], **sectors), _cell("disa_iql", [0.7, 0.8])], tmp_path)
    start, end = lines.index("## Success per sector"), lines.index("## Penalised minus reference")
    section = lines[start:end]
    rows = [ln for ln in section if ln.startswith("| quarter |")]
    assert len(rows) == 1  # DiSA-IQL's runs have no sector metrics: no row
    assert rows[0].startswith("| quarter | IQL | 10.0 [") and "| 40.0 [" in rows[0]
    partial = _report([_cell("iql", [0.5], missing=[1, 2], **sectors)], tmp_path)
    assert "| quarter | IQL (1 of 3 seeds) | 50.0 | 100.0 | 50.0 | +50.0 |" in partial  # no CI
    (diff,) = [ln for ln in lines if ln.startswith("| quarter | DiSA-IQL - IQL |")]
    # all goals: mean(70, 80) - mean(50, 60) = +20 points; the same on the unseen goals
    assert diff.startswith("| quarter | DiSA-IQL - IQL | +20.0 [") and diff.count("+20.0") == 2
    assert "## Penalised minus reference" not in "\n".join(partial)  # no penalised algorithm
    png = tmp_path / "figures" / "sectors_quarter.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow  # about a minute; the attribution smoke study runs by default
def test_smoke_shifts_end_to_end(tmp_path):
    output = _reproduce(
        tmp_path, "study=shifts", "profile.algos=[bc]", "study.tasks=[quarter,radial]"
    )
    results = tmp_path / "results" / "shifts"
    report = (results / "REPORT.md").read_text()
    assert "missing" not in report
    assert re.search(r"\| quarter \| BC \| \S+ \[.*\] \| \S+ \[.*\] \| \S+ \[.*\] \| [+-]", report)
    assert re.search(r"\| radial \| BC \| (\S+ \[.*\]) \| - \| \1 \| - \|", report)
    assert "| quarter | BC |" in output  # the table is the printed summary
    png = results / "figures" / "shift_severity.png"
    assert png.read_bytes()[:4] == b"\x89PNG" and "figures/shift_severity.png" in report
    assert len((results / "runs.jsonl").read_text().splitlines()) == 2 * 2
