"""Batched evaluation: fixed goals, metrics, saved trajectories and figure, checkpoint CLI."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from train_helpers import compose_train, read_json

from disa_iql.evaluate import evaluate_policy, evaluation_goals
from disa_iql.train.app import run
from disa_iql.train.checkpoint import FORMAT, LATEST, load_checkpoint, load_policy
from disa_iql.train.evaluate import main


def _still(td: TensorDictBase) -> TensorDictBase:
    """A policy that never moves (zero wave amplitude and curvature)."""
    td.set("action", torch.zeros(*td.batch_size, 5))
    return td


@pytest.fixture(scope="module")
def checkpoint(tiny_dataset, tmp_path_factory):
    """``latest.pt`` of a 20-step BC run (with its figures)."""
    run_dir = tmp_path_factory.mktemp("bc_run")
    keys = ("steps", "log_interval", "eval_interval", "checkpoint_interval")
    short = [f"experiment.{key}={20 if key == 'steps' else 10}" for key in keys]
    run(compose_train(tiny_dataset, *short, "experiment.figures=true", algo="bc"), run_dir)
    return run_dir / "checkpoints" / LATEST


def test_a_run_writes_its_figures(checkpoint):
    """``experiment.figures=true`` (the default): the curves and the final trajectories;
    test_train.py checks that ``false`` writes neither."""
    run_dir = checkpoint.parents[1]
    for name in ("curves.png", "eval/trajectories.png"):
        png = (run_dir / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000, name


def test_goals_are_a_fixed_prefix_of_the_500():
    assert torch.equal(evaluation_goals(8), evaluation_goals(500)[:8])
    assert torch.equal(evaluation_goals(), evaluation_goals())


def test_failures_count_the_step_limit_and_rng_is_untouched():
    state = torch.get_rng_state()
    result = evaluate_policy(_still, n_goals=6, max_steps=12, seen=("left", (0.3, 0.8)))
    assert torch.equal(torch.get_rng_state(), state)
    m = result.metrics
    assert m["success_rate"] == 0.0 and m["average_steps"] == 12.0
    assert m["average_return"] == pytest.approx(result.episodes.returns.double().mean().item())
    left = evaluation_goals(6)[:, 0] < 0
    assert m["seen_final_distance"] == pytest.approx(
        result.episodes.final_distance[left].double().mean().item()
    )


def test_checkpoint_policy_is_deterministic(checkpoint):
    policy, meta, step = load_policy(checkpoint, torch.device("cpu"))
    assert step == 20 and meta.config["algo"]["name"] == "bc"
    a = evaluate_policy(policy, n_goals=4, max_steps=15).metrics
    assert evaluate_policy(policy, n_goals=4, max_steps=15).metrics == a


def test_cli_writes_metrics_trajectories_and_figure(checkpoint, tmp_path):
    args = [str(checkpoint), "--task", "ood", "--goals", "8", "--max-steps", "20"]
    metrics = main([*args, "--device", "cpu", "--out", str(tmp_path)])
    assert {"success_rate", "seen_success_rate", "unseen_average_steps"} <= set(metrics)
    assert not any(k.startswith(("left_", "right_")) for k in metrics)  # one vocabulary
    assert read_json(tmp_path / "metrics.json") == metrics
    with np.load(tmp_path / "trajectories.npz") as f:
        assert f["com"].shape[:2] == (8, 21) and f["goals"].shape == (8, 2)
        assert np.array_equal(f["goals"], evaluation_goals(8).numpy())
    assert (tmp_path / "trajectories.png").stat().st_size > 10_000


def test_interrupted_checkpoint_write_keeps_the_previous_one(checkpoint, tmp_path, monkeypatch):
    import disa_iql.train.checkpoint as ckpt

    state = load_checkpoint(checkpoint)
    path = tmp_path / LATEST
    path.write_bytes(checkpoint.read_bytes())

    def crash(obj, f):
        f.write(b"half a checkpoint")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.torch, "save", crash)
    policy, meta, _ = load_policy(checkpoint, torch.device("cpu"))
    algo = ckpt.build_algorithm(meta, torch.device("cpu"))
    with pytest.raises(OSError, match="disk full"):
        ckpt.save_checkpoint(path, algo, meta, 99, [], torch.Generator())
    assert load_checkpoint(path)["step"] == state["step"]


class _NotAWeight:
    pass


def test_checkpoints_load_weights_only(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "payload": _NotAWeight()}, path)
    with pytest.raises(Exception, match="[Ww]eights only load failed"):
        load_checkpoint(path)
    torch.save({"format": "other"}, path)
    with pytest.raises(ValueError, match="not a training checkpoint"):
        load_checkpoint(path)
