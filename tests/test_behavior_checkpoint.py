"""The behaviour checkpoint shipped in the repository (checkpoints/behavior/)."""

from __future__ import annotations

from pathlib import Path

import pytest

from disa_iql.behavior.checkpoint import load_behavior_policy
from disa_iql.evaluate import evaluate_policy

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "behavior"


def test_shipped_behavior_policy_reaches_95_percent_on_500_goals():
    if not (SHIPPED / "policy.pt").exists():
        pytest.fail(f"the behaviour checkpoint is missing from {SHIPPED}: run `make behavior`")
    policy, meta = load_behavior_policy(SHIPPED)
    result = evaluate_policy(policy, action_mode=meta["env"]["action_mode"], n_goals=500)
    assert result.metrics["success_rate"] >= 0.95, result.metrics
    assert result.metrics["success_rate"] == pytest.approx(meta["metrics"]["success_rate"])
    assert result.metrics["average_steps"] < 60
