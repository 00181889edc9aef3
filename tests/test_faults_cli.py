"""Fault injection on the command lines (issue 27): multirun summaries of failed sweeps, the
reproduction's child processes on signals, dataset generation on a full disk, and user errors
that must be one line."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import hydra
import pytest
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

REPO = Path(__file__).resolve().parents[1]

# -- 3: multirun summaries -------------------------------------------------------------------

SWEEP_CONFIG = """
seed: 0
fail: false
task: {name: in_dist}
algo: {name: bc}
hydra:
  sweep: {dir: sweep, subdir: "job${hydra.job.num}_seed${seed}"}
  callbacks:
    summary: {_target_: disa_iql.train.summary_callback.SummaryCallback}
"""


def _job(cfg: DictConfig) -> None:
    """A job with the training app's summary callback: fails on ``fail=true``."""
    if cfg.fail:
        raise ValueError("no dataset at /nowhere | fix the path")
    out = Path(HydraConfig.get().runtime.output_dir)
    results = {"run": out.name, "seed": cfg.seed, "metrics": {"success_rate": 0.5}}
    (out / "results.json").write_text(json.dumps(results))


def _sweep(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, *overrides: str) -> None:
    """A real Hydra multirun (basic launcher) of :func:`_job`, in this process; a failed job
    ends it with ``SystemExit`` as on the command line."""
    (tmp_path / "sweep.yaml").write_text(SWEEP_CONFIG)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", ["sweep", "-m", *overrides])
    app = hydra.main(version_base="1.3", config_path=str(tmp_path), config_name="sweep")(_job)
    with pytest.raises(SystemExit):
        app()


def _summary_rows(sweep: Path) -> list[dict[str, str]]:
    with (sweep / "summary.csv").open() as f:
        return list(csv.DictReader(f))


def test_a_multirun_with_a_failed_job_lists_it_with_its_error(tmp_path, monkeypatch, capsys):
    _sweep(tmp_path, monkeypatch, "fail=false,true")
    rows = _summary_rows(tmp_path / "sweep")
    assert [(r["run"], r["status"]) for r in rows] == [
        ("job0_seed0", "ok"),
        ("job1_seed0", "failed"),
    ]
    assert rows[1]["error"] == "ValueError: no dataset at /nowhere | fix the path"
    assert rows[1]["task"] == "in_dist" and rows[0]["success_rate"] == "0.5"
    markdown = (tmp_path / "sweep" / "summary.md").read_text()
    assert markdown.splitlines()[-1].startswith("| job1_seed0 | in_dist | bc |")
    assert markdown.endswith(
        "| failed |  | ValueError: no dataset at /nowhere \\| fix the path |\n"
    )
    assert "job1_seed0 failed (ValueError: no dataset" in capsys.readouterr().err


def test_a_sweep_whose_jobs_all_fail_replaces_the_previous_summary(tmp_path, monkeypatch):
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "summary.md").write_text("| run | status |\n|---|---|\n| job0_seed0 | ok |\n")
    (sweep / "summary.csv").write_text("run,status\njob0_seed0,ok\n")
    _sweep(tmp_path, monkeypatch, "fail=true", "seed=0,1")
    rows = _summary_rows(sweep)
    assert [(r["run"], r["status"]) for r in rows] == [
        ("job0_seed0", "failed"),
        ("job1_seed1", "failed"),
    ]
    assert "| ok |" not in (sweep / "summary.md").read_text()


# -- 6: the reproduction's children on signals ----------------------------------------------

#: a child of the reproduction standing for a training run: on SIGINT / SIGTERM it takes a
#: moment to checkpoint (writes ``checkpointed``) and exits with 128 + signal
TRAINING_CHILD = """
import os, signal, sys, time
from pathlib import Path
caught = []
for s in (signal.SIGINT, signal.SIGTERM):
    signal.signal(s, lambda n, f: caught.append(n))
Path(sys.argv[1], "child.pid").write_text(str(os.getpid()))
while not caught:
    time.sleep(0.05)
time.sleep(0.5)
Path(sys.argv[1], "checkpointed").write_text(str(caught[0]))
sys.exit(128 + caught[0])
"""
#: the reproduction's step: ``run_command`` of the training child
PARENT = "import sys; from disa_iql.study.launch import run_command; run_command(sys.argv[1:])"


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _start_parent(tmp_path: Path) -> tuple[subprocess.Popen, int]:
    """The reproduction's step running the training child; returns it and the child's pid."""
    command = [sys.executable, "-c", PARENT, sys.executable, "-c", TRAINING_CHILD, str(tmp_path)]
    with (tmp_path / "output").open("w") as out:  # a file: an orphan keeps no pipe open
        parent = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 120
    while not (tmp_path / "child.pid").exists():
        assert parent.poll() is None and time.monotonic() < deadline, _output(tmp_path)
        time.sleep(0.05)
    return parent, int((tmp_path / "child.pid").read_text())


def _output(tmp_path: Path) -> str:
    return (tmp_path / "output").read_text()


def _end(*pids: int) -> None:
    """SIGKILL what a failed check left running."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "sig", [signal.SIGTERM, pytest.param(signal.SIGINT, marks=pytest.mark.slow)]
)
def test_a_signal_to_the_reproduction_stops_its_child_and_waits_for_it(tmp_path, sig):
    parent, child = _start_parent(tmp_path)
    try:
        parent.send_signal(sig)
        parent.wait(timeout=60)
        assert not _alive(child), "the child outlived the reproduction"
        assert (tmp_path / "checkpointed").exists(), "the reproduction did not wait for it"
        assert parent.returncode == 128 + sig, _output(tmp_path)
        assert f"signal {int(sig)}: reproduction stopped" in _output(tmp_path)
    finally:
        _end(parent.pid, child)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG")
@pytest.mark.slow  # real SIGKILL of a process tree
def test_the_child_of_a_killed_reproduction_stops_on_its_own(tmp_path):
    parent, child = _start_parent(tmp_path)
    try:
        parent.kill()
        parent.wait(timeout=60)
        deadline = time.monotonic() + 30
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(child), "the child of a SIGKILLed reproduction went on"
        assert (tmp_path / "checkpointed").read_text() == str(int(signal.SIGINT))
    finally:
        _end(child)


def test_a_surviving_training_group_is_named_before_training_again(tmp_path):
    from disa_iql.study.children import GROUP_FILE, SurvivorError, run_child

    survivor = subprocess.Popen(["sleep", "60"], start_new_session=True)
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / GROUP_FILE).write_text(json.dumps({"group": survivor.pid, "command": "train -m"}))
    try:
        command = [sys.executable, "-c", "pass", f"hydra.sweep.dir={sweep}"]
        with pytest.raises(SurvivorError, match=f"process group {survivor.pid} .*kill -TERM"):
            run_child(command)
        survivor.kill()
        survivor.wait()
        assert run_child(command) == 0  # the group is gone: its record is deleted
        assert list(sweep.iterdir()) == []
    finally:
        survivor.kill()
        survivor.wait()


# -- 7: dataset generation on a full disk ----------------------------------------------------


def _tmpfs(path: Path, options: str):
    """Mount a tmpfs with ``options`` at ``path`` for a test (skips where that is not
    permitted), then unmount it."""
    path.mkdir()
    mount = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True
    )
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root): {mount.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=True)


@pytest.fixture
def small_disk(tmp_path: Path):
    """A 256 KiB tmpfs at ``tmp_path / "disk"``."""
    yield from _tmpfs(tmp_path / "disk", "size=256k")


@pytest.fixture
def read_only_dir(tmp_path: Path):
    """A read-only file system at ``tmp_path / "ro"`` (root may write anywhere else)."""
    yield from _tmpfs(tmp_path / "ro", "ro,size=64k")


@pytest.mark.slow  # a generation subprocess
def test_generation_on_a_full_disk_is_one_line_and_leaves_nothing(small_disk, tmp_path):
    command = [
        sys.executable,
        "-m",
        "disa_iql.data",
        "generate",
        "behavior_source=scripted",
        "dataset.n_episodes=200",
        "dataset.max_steps=20",
        "num_envs=8",
        "progress=false",
        f"out_dir={small_disk}",
        f"hydra.run.dir={tmp_path / 'log'}",
    ]
    proc = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr[-3000:]  # not 135 (SIGBUS)
    assert proc.stderr.startswith(f"error: cannot write the dataset {small_disk / 'in_dist'}: ")
    assert "No space left on device" in proc.stderr and len(proc.stderr.splitlines()) == 1
    assert list(small_disk.iterdir()) == []  # neither the dataset nor its partial write


# -- 9: user errors are one line -------------------------------------------------------------


def test_a_plugin_module_that_does_not_exist_is_one_line(monkeypatch, capsys):
    from disa_iql.plugins import load_plugins

    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    monkeypatch.setenv("DISA_IQL_PLUGINS", "no_such_zoo_module")
    with pytest.raises(SystemExit) as stopped:
        load_plugins()  # as the apps call it, while their modules are imported
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: plugin module 'no_such_zoo_module' (from DISA_IQL_PLUGINS")
    assert len(err.splitlines()) == 1 and "PYTHONPATH" in err


@pytest.mark.slow  # a training app subprocess
def test_a_missing_plugin_stops_the_training_app_in_one_line():
    env = {**os.environ, "DISA_IQL_PLUGINS": "no_such_zoo_module", "HYDRA_FULL_ERROR": "0"}
    proc = subprocess.run(
        [sys.executable, "-m", "disa_iql.train"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    assert proc.stderr.startswith("error: plugin module 'no_such_zoo_module'")


@pytest.mark.parametrize("goal", [[0.5], [[0.5, 0.1, 0.2]], "ab", [[0.4], [0.3]]])
def test_a_gymnasium_goal_of_the_wrong_shape_names_the_expected_one(goal):
    from envs.errors import EnvInputError
    from envs.gym_wrapper import SoftSnakeGymEnv

    env = SoftSnakeGymEnv()
    with pytest.raises(EnvInputError, match=r"an \(x, y\) pair .*in metres, shape \(2,\), got"):
        env.reset(options={"goal": goal})
    obs, info = env.reset(options={"goal": (0.4, 0.3)})  # the right shape still works
    assert info["goal"].tolist() == pytest.approx([0.4, 0.3]) and obs.shape == (
        env.observation_space.shape
    )


def _one_line_error(capsys: pytest.CaptureFixture, stopped: pytest.ExceptionInfo) -> str:
    """The one stderr line of a CLI stopped by an expected error (exit status 2)."""
    err = capsys.readouterr().err
    assert stopped.value.code == 2 and len(err.splitlines()) == 1, err
    return err


def test_a_read_only_png_of_data_info_is_one_line(tiny_dataset, read_only_dir, capsys):
    from disa_iql.data.info import main as info_main

    with pytest.raises(SystemExit) as stopped:
        info_main([str(tiny_dataset), "--no-checksums", "--png", str(read_only_dir / "f.png")])
    err = _one_line_error(capsys, stopped)
    assert err.startswith(f"error: cannot write the coverage figure {read_only_dir / 'f.png'}")
    assert "Read-only file system" in err and "--png" in err


def test_a_read_only_out_of_behavior_compare_is_one_line(tmp_path, read_only_dir, capsys):
    from disa_iql.behavior.compare import main as compare_main

    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("env_steps,success_rate\n1000,0.5\n2000,0.75\n")
    with pytest.raises(SystemExit) as stopped:
        compare_main([str(run), "--out", str(read_only_dir / "curves.png")])
    err = _one_line_error(capsys, stopped)
    assert err.startswith(f"error: cannot write the figure {read_only_dir / 'curves.png'}")
    assert "Read-only file system" in err and "--out" in err


def _finished_run(sweep: Path, results: str) -> Path:
    """A run directory of BC on in_dist, seed 0, with ``results`` as its results.json."""
    run = sweep / "in_dist" / "bc-0123456789ab_seed0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"algo": {"name": "bc"}}))
    (run / "results.json").write_text(results)
    return run


@pytest.mark.parametrize(
    "results, problem",
    [
        ('{"metrics": {"success_rate": 0.5, "avera', "unreadable"),
        ('{"metrics": {"success_rate": NaN}}', r"metrics \{'success_rate': nan\} .* not finite"),
    ],
)
def test_a_report_over_a_damaged_results_json_names_the_file_and_run(tmp_path, results, problem):
    from disa_iql.errors import UserError
    from disa_iql.study.records import read_run

    run = _finished_run(tmp_path, results)
    with pytest.raises(UserError, match=problem) as error:  # one line: error: ...
        read_run(run, 0)
    assert str(error.value).startswith(f"{run / 'results.json'}: ")
    assert f"run {run.name}" in str(error.value) and f"delete {run} to train" in str(error.value)
