"""The training CLI in subprocesses: SIGKILL / SIGTERM and resume, multirun launchers."""

from __future__ import annotations

import csv
import signal
import time
from pathlib import Path

import pytest
from train_helpers import compose_train, read_json, tiny_overrides, train_cli

from disa_iql.train.app import run
from disa_iql.train.checkpoint import LATEST, load_checkpoint

#: slow enough to be killed mid-run: checkpoints every 20 steps
KILLABLE = [
    "experiment.steps=400",
    "experiment.checkpoint_interval=20",
    "experiment.eval_interval=200",
]


def _wait_for_checkpoint(proc, path: Path, min_step: int, timeout: float = 120) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        if path.exists():
            step = load_checkpoint(path)["step"]
            if step >= min_step:
                return step
        time.sleep(0.2)
    raise TimeoutError(f"no checkpoint at step >= {min_step} after {timeout} s")


@pytest.mark.parametrize(
    "signum", [signal.SIGKILL, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)]
)
@pytest.mark.slow  # the CLI's resume; test_train's in-process resume is the fast check
def test_killed_run_resumes_with_the_same_command(tiny_dataset, tmp_path, signum):
    run_dir = tmp_path / "run"
    args = [*tiny_overrides(tiny_dataset, *KILLABLE), f"hydra.run.dir={run_dir}"]
    proc = train_cli(args, tmp_path)
    _wait_for_checkpoint(proc, run_dir / "checkpoints" / LATEST, min_step=40)
    proc.send_signal(signum)
    output = proc.communicate(timeout=60)[0]
    assert proc.returncode == -signum if signum == signal.SIGKILL else 128 + signum, output
    assert not (run_dir / "results.json").exists()
    killed_at = load_checkpoint(run_dir / "checkpoints" / LATEST)["step"]
    assert killed_at < 400

    proc = train_cli(args, tmp_path)
    output = proc.communicate(timeout=300)[0]
    assert proc.returncode == 0, output
    assert f"resuming {run_dir} from step {killed_at}" in output
    reference = run(compose_train(tiny_dataset, *KILLABLE), tmp_path / "uninterrupted")
    assert read_json(run_dir / "results.json")["metrics"] == reference["metrics"]


def test_config_error_is_reported_before_training(tiny_dataset, tmp_path):
    proc = train_cli([*tiny_overrides(tiny_dataset), "experiment.stpes=10"], tmp_path)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode != 0
    assert "Key 'stpes' not in 'ExperimentConfig'" in output
    assert not (tmp_path / "runs").exists()  # failed at composition: no run directory

    proc = train_cli([*tiny_overrides(tmp_path / "missing")], tmp_path, full_error=False)
    output = proc.communicate(timeout=120)[0]
    assert proc.returncode == 2 and "Traceback" not in output
    assert "error: task.dataset=" in output and "make datasets" in output


def _summary(sweep_dir: Path) -> list[dict[str, str]]:
    assert (sweep_dir / "summary.md").exists()
    with (sweep_dir / "summary.csv").open() as f:
        return list(csv.DictReader(f))


def test_joblib_multirun_over_two_penalties_writes_a_summary(tiny_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    args = ["-m", *tiny_overrides(tiny_dataset), "penalty=count,tv", f"hydra.sweep.dir={sweep}",
            "hydra.launcher.n_jobs=2"]  # fmt: skip
    output = train_cli(args, tmp_path).communicate(timeout=400)[0]
    rows = _summary(sweep)
    assert sorted(r["penalty"] for r in rows) == ["count", "tv"], output
    assert all(r["status"] == "ok" and 0 <= float(r["success_rate"]) <= 1 for r in rows)
    assert (sweep / "in_dist" / "disa_iql_tv_seed0" / "results.json").exists()


@pytest.mark.slow  # another launcher; the joblib multirun above is the fast check
def test_submitit_local_launcher(tiny_dataset, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = tmp_path / "sweep"
    args = ["-m", *tiny_overrides(tiny_dataset, "experiment.steps=50", algo="bc"),
            "hydra/launcher=submitit", f"hydra.sweep.dir={sweep}"]  # fmt: skip
    output = train_cli(args, tmp_path).communicate(timeout=400)[0]
    rows = _summary(sweep)
    assert [(r["algo"], r["status"]) for r in rows] == [("bc", "ok")], output
    assert (sweep / ".submitit").is_dir()


def test_ray_launcher_config_composes_when_the_plugin_is_installed(tiny_dataset):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    from hydra import compose, initialize_config_dir

    from disa_iql.train.app import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", ["hydra/launcher=ray_local"], return_hydra_config=True)
    assert "ray" in cfg.hydra.launcher._target_
