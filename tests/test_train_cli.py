"""The training CLI: SIGKILL / SIGTERM and resume (subprocesses), config errors and multirun
launchers (in this process, and again in subprocesses in the slow tier)."""

from __future__ import annotations

import csv
import signal
import time
from pathlib import Path

import pytest
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli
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


def _env(full_error: bool) -> dict[str, str]:
    """The training app's environment in these tests (as train_helpers.train_cli sets it)."""
    return {"WANDB_SILENT": "true", "HYDRA_FULL_ERROR": "1" if full_error else "0"}


# SUBPROCESS (slow): the same commands in new processes; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_config_error_is_reported_before_training(tiny_dataset, tmp_path, capsys, in_process):
    args = [*tiny_overrides(tiny_dataset), "experiment.stpes=10"]
    result = run_cli(in_process, "disa_iql.train", args, capsys, cwd=tmp_path, env=_env(True))
    assert result.code != 0
    assert "Key 'stpes' not in 'ExperimentConfig'" in result.output
    assert not (tmp_path / "runs").exists()  # failed at composition: no run directory

    args = tiny_overrides(tmp_path / "missing")
    result = run_cli(in_process, "disa_iql.train", args, capsys, cwd=tmp_path, env=_env(False))
    assert result.code == 2 and "Traceback" not in result.output
    assert "error: task.dataset=" in result.output and "make datasets" in result.output


#: a second or two per run: the summary's checks do not depend on the run's size
FEW_STEPS = [
    "experiment.steps=20",
    "experiment.log_interval=10",
    "experiment.eval_interval=20",
    "experiment.eval_goals=4",
    "experiment.final_eval_goals=4",
    "experiment.eval_max_steps=10",
    "experiment.checkpoint_interval=20",
]


def _summary(sweep_dir: Path) -> list[dict[str, str]]:
    assert (sweep_dir / "summary.md").exists()
    with (sweep_dir / "summary.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize(
    "in_process, n_jobs",
    [
        # joblib's launcher with one job at a time runs them in this process (no loky workers)
        pytest.param(True, 1, id="in_process"),
        # two loky workers, each a new process importing torch; the in-process run of this
        # test and test_the_default_launcher_is_joblib_on_every_core are the fast checks
        pytest.param(False, 2, id="subprocess", marks=pytest.mark.slow),
    ],
)
def test_joblib_multirun_over_two_penalties_writes_a_summary(
    tiny_dataset, tmp_path, capsys, in_process, n_jobs
):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        *tiny_overrides(tiny_dataset, *FEW_STEPS),
        "penalty=count,tv",
        f"hydra.sweep.dir={sweep}",
        f"hydra.launcher.n_jobs={n_jobs}",
    ]
    result = run_cli(in_process, "disa_iql.train", args, capsys, cwd=tmp_path, env=_env(True))
    rows = _summary(sweep)
    assert sorted(r["penalty"] for r in rows) == ["count", "tv"], result.output
    assert all(r["status"] == "ok" and 0 <= float(r["success_rate"]) <= 1 for r in rows)
    assert (sweep / "in_dist" / "disa_iql_tv_seed0" / "results.json").exists()


def test_the_default_launcher_is_joblib_on_every_core():
    """``-m`` without a launcher override: conf/hydra/launcher/parallel.yaml (joblib, every
    core) and the summary callback, as the subprocess multirun above runs them."""
    from hydra import compose, initialize_config_dir

    from disa_iql.train.app import CONFIG_DIR

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", ["hydra.launcher.n_jobs=2"], return_hydra_config=True)
        default = compose("train", [], return_hydra_config=True)
    launcher = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"
    assert cfg.hydra.launcher._target_ == default.hydra.launcher._target_ == launcher
    assert default.hydra.launcher.n_jobs == -1 and cfg.hydra.launcher.n_jobs == 2
    summary = "disa_iql.train.summary_callback.SummaryCallback"
    assert default.hydra.callbacks.summary._target_ == summary


@pytest.mark.slow  # another launcher; the joblib multirun above is the fast check
def test_submitit_local_launcher(tiny_dataset, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        *tiny_overrides(tiny_dataset, "experiment.steps=50", algo="bc"),
        "hydra/launcher=submitit",
        f"hydra.sweep.dir={sweep}",
    ]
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


def test_an_in_process_run_leaves_the_process_as_it_was(tmp_path, capsys, caplog):
    """A job of the app in this process (Hydra configures its logging: a console and a job-log
    handler on the root logger) leaves the next tests of the worker the process they expect."""
    import logging
    import os
    import sys

    from hydra.core.global_hydra import GlobalHydra

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    cwd, environ, argv = os.getcwd(), dict(os.environ), list(sys.argv)
    run_dir = tmp_path / "run"
    args = [*tiny_overrides(tmp_path / "missing"), f"hydra.run.dir={run_dir}"]
    result = run_cli(True, "disa_iql.train", args, capsys, cwd=tmp_path, env=_env(False))
    assert result.code == 2 and "error: task.dataset=" in result.err  # the job ran: its log
    assert (run_dir / "train.log").exists()  # file is Hydra's logging of the job
    assert root.handlers == handlers and root.level == level
    assert all(getattr(h, "stream", None) is None or not h.stream.closed for h in root.handlers)
    assert (os.getcwd(), dict(os.environ), sys.argv) == (cwd, environ, argv)
    assert not GlobalHydra.instance().is_initialized()
    with caplog.at_level(logging.INFO):
        logging.getLogger("disa_iql.test").info("after the run")
    assert [r.getMessage() for r in caplog.records] == ["after the run"]
    assert "after the run" not in (run_dir / "train.log").read_text() + capsys.readouterr().out
