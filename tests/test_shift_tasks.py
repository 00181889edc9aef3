"""The harder shifts beside ``ood`` (issue 12): a quarter-annulus and a radial-split task."""

from __future__ import annotations

import json
import math

import pytest
import torch
from data_helpers import make_tiny_dataset
from hydra import compose, initialize_config_dir

from disa_iql.data import open_dataset
from disa_iql.errors import ConfigError
from disa_iql.evaluate import evaluate_policy, evaluation_goals
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.config import check_dataset_matches
from envs.controllers import ScriptedController
from envs.factory import make_env
from envs.goals import goal_sector


def _angles_radii(goals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    angle = torch.atan2(goals[:, 1], goals[:, 0]).remainder(2 * math.pi)
    return angle, goals.norm(dim=-1)


@pytest.mark.parametrize(("region", "radii", "sector"), [("quarter", (0.3, 0.8), 1),
                                                          ("full", (0.3, 0.55), None)])  # fmt: skip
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
