"""End-to-end training on a tiny dataset: every algorithm, resume, config errors, loggers."""

from __future__ import annotations

import shutil

import pytest
import torch
from data_helpers import make_tiny_dataset
from hydra.errors import ConfigCompositionException
from omegaconf.errors import OmegaConfBaseException
from train_helpers import compose_train, read_json

from disa_iql.train.app import run
from disa_iql.train.checkpoint import LATEST, load_checkpoint
from disa_iql.train.config import ConfigError
from disa_iql.train.loop import SimulatedFailure

RUN_FILES = [
    "config.yaml",
    "config.json",
    "code_version.json",
    "metrics.csv",
    "metrics.json",
    f"checkpoints/{LATEST}",
    "eval/metrics.json",
    "eval/trajectories.npz",
    "results.json",
]
FIGURES = ["eval/trajectories.png", "curves.png"]  # unless experiment.figures=false
METRICS = {"success_rate", "average_return", "average_steps", "final_distance"}


@pytest.fixture(scope="module")
def ood_dataset(tmp_path_factory):
    """Tiny dataset with goals in the left half only (the ``ood`` task's data)."""
    return make_tiny_dataset(tmp_path_factory.mktemp("datasets") / "ood", goal_region="left")


@pytest.mark.parametrize("algo", ["bc", "cql", "iql", "disa_iql", "td3_bc"])
def test_each_algorithm_trains_and_writes_results(tiny_run, algo):
    run_dir = tiny_run(algo)
    results = read_json(run_dir / "results.json")
    for name in RUN_FILES:
        assert (run_dir / name).is_file(), name
    for name in FIGURES:  # experiment.figures=false (test_evaluate.py checks them written)
        assert not (run_dir / name).exists(), name
    # the full-annulus data covers every evaluation goal: all of them are seen
    assert set(results["metrics"]) == METRICS | {f"seen_{m}" for m in METRICS}
    assert results["metrics"]["seen_success_rate"] == results["metrics"]["success_rate"]
    assert all(torch.isfinite(torch.tensor(list(results["final_losses"].values()))))
    rows = read_json(run_dir / "metrics.json")
    assert [r["step"] for r in rows] == [50, 100, 150, 200]
    assert "eval_success_rate" in rows[-1] and any(k.startswith("loss_") for k in rows[-1])
    assert load_checkpoint(run_dir / "checkpoints" / LATEST)["step"] == 200
    if algo == "disa_iql":  # the count penalty: counts fitted on the dataset, T_max = steps
        assert results["counts"]["median_count"] > 1
        assert read_json(run_dir / "config.json")["algo"]["total_steps"] == 200
        # alpha_0 (1 - t / T_max) with t = 199 at the last of T_max = 200 updates
        assert rows[-1]["alpha"] == pytest.approx(0.1 / 200)
    if algo == "td3_bc":  # the paper's standardised observations; the actor every 2nd step
        assert results["preprocess"]["observation"] == "standardize"
        assert all("loss_actor" in r and "lmbd" in r for r in rows)  # logged at even steps


def test_disa_with_the_ensemble_penalty_trains_its_critics(tiny_run):
    run_dir = tiny_run("disa_iql", "penalty=ensemble")
    results = read_json(run_dir / "results.json")
    assert results["penalty"] == "ensemble" and results["counts"] == {}  # reads no counts
    rows = [r for r in read_json(run_dir / "metrics.json") if "loss_ensemble" in r]
    assert [r["step"] for r in rows] == [50, 100, 150, 200]
    assert rows[-1]["loss_ensemble"] < rows[0]["loss_ensemble"]  # fitted to the TD target
    assert all(r["ensemble_std"] > 0 and r["penalty"] >= 0 for r in rows)
    state = load_checkpoint(run_dir / "checkpoints" / LATEST)
    assert any(key.startswith("penalty.critic_params.") for key in state["loss"])
    assert [g["name"] for g in state["optimizer"]["param_groups"]][-1] == "penalty"


def test_ood_task_reports_each_half(ood_dataset, tmp_path):
    results = run(compose_train(ood_dataset, "task=ood", algo="iql"), tmp_path)
    for part in ("seen_", "unseen_"):  # the data's region (x < 0) and the other half
        assert {f"{part}{m}" for m in METRICS} <= set(results["metrics"])
    rows = read_json(tmp_path / "metrics.json")
    assert not any(
        k.startswith(("left_", "right_", "eval_left_", "eval_right_"))
        for k in [*results["metrics"], *(k for r in rows for k in r)]
    )


SLOW_RESUMES = ("cql", "disa_iql", "disa_iql penalty=ensemble")


@pytest.mark.parametrize(
    "algo", ["iql", "td3_bc", *(pytest.param(a, marks=pytest.mark.slow) for a in SLOW_RESUMES)]
)
def test_resume_after_crash_gives_identical_metrics(tiny_dataset, tiny_run, tmp_path, algo):
    """Crash at step 130 (last checkpoint 100), restart: bit-identical to an uninterrupted run.

    IQL is the fast check (target networks, three optimisers); TD3+BC (fast) covers the
    policy delay's phase and the target noise (global RNG); CQL (slow here) covers sampled
    actions (global RNG) and the entropy temperature; DiSA-IQL (slow here) is resumed after a
    real SIGKILL in test_train_cli.py; its ensemble penalty's critics (slow here) are resumed
    through the checkpoint functions in test_ensemble_penalty.py."""
    algo, *overrides = algo.split()
    full_dir = tiny_run(algo, *overrides)
    full = read_json(full_dir / "results.json")
    crashed = compose_train(tiny_dataset, *overrides, "experiment.fail_at_step=130", algo=algo)
    with pytest.raises(SimulatedFailure):
        run(crashed, tmp_path / "resumed")
    assert not (tmp_path / "resumed" / "results.json").exists()
    assert load_checkpoint(tmp_path / "resumed" / "checkpoints" / LATEST)["step"] == 100
    resumed = run(compose_train(tiny_dataset, *overrides, algo=algo), tmp_path / "resumed")
    assert resumed["resumed_from"] == 100
    assert read_json(tmp_path / "resumed" / "results.json") == resumed  # returned as written
    assert resumed["metrics"] == full["metrics"]
    assert resumed["final_losses"] == full["final_losses"]
    assert read_json(tmp_path / "resumed/metrics.json") == read_json(full_dir / "metrics.json")


def test_rerunning_a_complete_run_keeps_its_results(tiny_dataset, tiny_run, tmp_path):
    shutil.copytree(tiny_run("bc"), tmp_path, dirs_exist_ok=True)
    first = read_json(tmp_path / "results.json")
    assert run(compose_train(tiny_dataset, algo="bc"), tmp_path) == first
    # records restored without the checkpoint (results/runs/): kept for the same config only
    shutil.rmtree(tmp_path / "checkpoints")
    assert run(compose_train(tiny_dataset, algo="bc"), tmp_path) == first
    assert not (tmp_path / "checkpoints").exists()
    with pytest.raises(ConfigError, match=r"algo.lr_actor: 0.0001 -> 0.001"):  # never overwritten
        run(compose_train(tiny_dataset, "algo.lr_actor=1e-3", algo="bc"), tmp_path)
    assert read_json(tmp_path / "results.json") == first


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("algo.expectle=0.9", "expectle"),  # typo in a key
        ("experiment.steps=many", "steps"),  # wrong type
        ("logger.wandb=ofline", "ofline"),  # not one of offline / online / disabled
        ("algo=td3bc", "td3bc"),  # unknown group option (td3_bc is one; td3 docs/extending.md's)
    ],
)
def test_config_errors_are_reported_at_composition(tiny_dataset, override, message):
    with pytest.raises((ConfigCompositionException, OmegaConfBaseException), match=message):
        compose_train(tiny_dataset, override)


def test_value_errors_are_reported_before_any_work(tiny_dataset, tmp_path):
    with pytest.raises(ConfigError, match="experiment.eval_interval=0 is out of range"):
        run(compose_train(tiny_dataset, "experiment.eval_interval=0"), tmp_path)
    with pytest.raises(ConfigError, match="make datasets"):
        run(compose_train(tmp_path / "missing"), tmp_path)
    with pytest.raises(ConfigError, match="goal_region"):  # a full-annulus dataset for task=ood
        run(compose_train(tiny_dataset, "task=ood"), tmp_path)
    # the penalty group is optional: an unknown name composes and leaves algo.penalty unset
    with pytest.raises(ConfigError, match=r"names no penalty config; valid penalties: chi2, "):
        run(compose_train(tiny_dataset, "penalty=typo"), tmp_path)
    assert not any(tmp_path.iterdir())


def test_resume_refuses_a_different_config(tiny_dataset, tmp_path):
    with pytest.raises(SimulatedFailure):
        run(compose_train(tiny_dataset, "experiment.fail_at_step=60", algo="bc"), tmp_path)
    with pytest.raises(ConfigError, match=r"algo.lr_actor: 0.0001 -> 0.001"):
        run(compose_train(tiny_dataset, "algo.lr_actor=1e-3", algo="bc"), tmp_path)
    with pytest.raises(ConfigError, match="resume=true"):
        run(compose_train(tiny_dataset, "resume=false", algo="bc"), tmp_path)


def test_wandb_offline_run(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = compose_train(tiny_dataset, "logger=wandb_offline", "experiment.steps=50", algo="bc")
    run(cfg, tmp_path)
    assert list((tmp_path / "wandb").glob("offline-run-*"))
    assert not (tmp_path / "torchrl_csv").exists()  # one plain sink: metrics.csv/.json
    assert "loss_bc" in (tmp_path / "metrics.csv").read_text()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("algo", ["cql", "disa_iql"])
def test_train_on_cuda(tiny_dataset, tmp_path, algo):
    """device=cuda: buffer, counts, losses and evaluation env on the GPU; resume works."""
    with pytest.raises(SimulatedFailure):
        run(
            compose_train(tiny_dataset, "device=cuda", "experiment.fail_at_step=130", algo=algo),
            tmp_path,
        )
    results = run(compose_train(tiny_dataset, "device=cuda", algo=algo), tmp_path)
    assert results["device"].startswith("cuda") and results["resumed_from"] == 100
    assert set(results["metrics"]) == METRICS
