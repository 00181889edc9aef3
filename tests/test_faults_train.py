"""Faults of training runs (issue 13): damaged checkpoints, two writers on one run directory,
run names that leave runs/."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from train_helpers import compose_train, read_json

import disa_iql.train.checkpoint as ckpt
from disa_iql.errors import CheckpointError, ConfigError
from disa_iql.runinfo import check_name, temporary_path
from disa_iql.train.app import run
from disa_iql.train.checkpoint import (
    LATEST,
    PREVIOUS,
    RunMeta,
    build_algorithm,
    checksum_path,
    load_checkpoint,
    load_policy,
    load_resumable,
    save_checkpoint,
)
from disa_iql.train.evaluate import main as evaluate_main
from disa_iql.train.lock import LOCK_FILE, RunLock
from disa_iql.train.loop import SimulatedFailure

DAMAGES = ["flipped", "truncated", "empty", "garbage"]


def damage(path: Path, kind: str) -> None:
    """Corrupt a file in place: two flipped bytes in the middle, half of it, nothing, noise."""
    data = path.read_bytes()
    mid = len(data) // 2
    new = {
        "flipped": data[:mid] + bytes([data[mid] ^ 0xFF, data[mid + 1] ^ 0xFF]) + data[mid + 2 :],
        "truncated": data[:mid],
        "empty": b"",
        "garbage": os.urandom(len(data)),
    }[kind]
    path.chmod(0o644)
    path.write_bytes(new)


@pytest.fixture(scope="module")
def uninterrupted(tiny_run):
    """Results of a 200-step BC run without interruption."""
    return json.loads((tiny_run("bc") / "results.json").read_text())


@pytest.fixture(scope="module")
def crashed(tiny_dataset, tmp_path_factory):
    """Run directory of a BC run crashed at step 130: latest.pt at 100, previous.pt at 50."""
    run_dir = tmp_path_factory.mktemp("crashed")
    with pytest.raises(SimulatedFailure):
        run(compose_train(tiny_dataset, "experiment.fail_at_step=130", algo="bc"), run_dir)
    return run_dir


def _copy(run_dir: Path, dst: Path) -> Path:
    shutil.copytree(run_dir, dst, copy_function=shutil.copyfile)
    return dst


def test_checkpoints_keep_two_with_sha256_sidecars(crashed):
    ckpts = crashed / "checkpoints"
    assert sorted(p.name for p in ckpts.iterdir()) == sorted(
        [LATEST, f"{LATEST}.sha256", PREVIOUS, f"{PREVIOUS}.sha256"]
    )  # no temporary file left
    for name, step in ((LATEST, 100), (PREVIOUS, 50)):
        digest = hashlib.sha256((ckpts / name).read_bytes()).hexdigest()
        assert (ckpts / f"{name}.sha256").read_text() == f"{digest}  {name}\n"  # sha256sum -c
        assert load_checkpoint(ckpts / name)["step"] == step
    assert not (crashed / LOCK_FILE).exists()  # released on the crash


@pytest.mark.parametrize(
    "kind", [DAMAGES[0], *(pytest.param(k, marks=pytest.mark.slow) for k in DAMAGES[1:])]
)  # one resume in the fast tier; every damage is detected in the test below
def test_damaged_latest_resumes_from_previous(
    tiny_dataset, crashed, uninterrupted, tmp_path, capsys, kind
):
    run_dir = _copy(crashed, tmp_path / "run")
    latest = run_dir / "checkpoints" / LATEST
    damage(latest, kind)
    capsys.readouterr()
    results = run(compose_train(tiny_dataset, algo="bc"), run_dir)
    err = capsys.readouterr().err
    assert f"{latest} is corrupted" in err
    assert f"resuming from {latest.with_name(PREVIOUS)} (step 50)" in err
    assert results["resumed_from"] == 50  # never from the damaged step-100 file
    assert results["metrics"] == uninterrupted["metrics"]
    assert results["final_losses"] == uninterrupted["final_losses"]
    assert load_checkpoint(latest)["step"] == 200  # rewritten, verified


def test_both_checkpoints_damaged_is_one_error(crashed, tmp_path):
    ckpts = _copy(crashed, tmp_path / "run") / "checkpoints"
    damage(ckpts / LATEST, "flipped")
    damage(ckpts / PREVIOUS, "truncated")
    with pytest.raises(CheckpointError, match="no usable checkpoint") as info:
        load_resumable(ckpts)
    assert str(ckpts / LATEST) in str(info.value) and str(ckpts / PREVIOUS) in str(info.value)


@pytest.mark.parametrize("sidecar", [True, False], ids=["sha256", "no_sidecar"])
@pytest.mark.parametrize("kind", DAMAGES)
def test_damaged_checkpoint_is_a_checkpoint_error_naming_it(crashed, tmp_path, kind, sidecar):
    ckpts = _copy(crashed, tmp_path / "run") / "checkpoints"
    path = ckpts / LATEST
    if not sidecar:  # a checkpoint of an older version: only what torch.load notices
        if kind == "flipped":
            pytest.skip("without a checksum two flipped weight bytes may load")
        checksum_path(path).unlink()
    damage(path, kind)
    with pytest.raises(CheckpointError) as info:
        load_policy(path, torch.device("cpu"))
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    assert ("corrupted" if sidecar else "not a readable checkpoint") in message


def test_a_damaged_sidecar_is_a_checkpoint_error(crashed, tmp_path):
    path = _copy(crashed, tmp_path / "run") / "checkpoints" / LATEST
    checksum_path(path).write_bytes(os.urandom(80))
    with pytest.raises(CheckpointError, match=f"{path} is corrupted"):
        load_checkpoint(path)


def test_evaluate_cli_reports_a_corrupted_checkpoint(crashed, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    path = _copy(crashed, tmp_path / "run") / "checkpoints" / LATEST
    damage(path, "flipped")
    with pytest.raises(SystemExit) as info:
        evaluate_main([str(path), "--device", "cpu", "--goals", "2"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path} is corrupted") and err.count("\n") == 1


def test_checkpoint_without_sidecar_loads_unverified_once(crashed, tmp_path, capsys):
    path = _copy(crashed, tmp_path / "run") / "checkpoints" / LATEST
    checksum_path(path).unlink()  # as written before checksums
    capsys.readouterr()
    assert load_checkpoint(path)["step"] == load_checkpoint(path)["step"] == 100
    assert capsys.readouterr().err.count(f"warning: {path} has no latest.pt.sha256") == 1


def _saver(crashed: Path):
    """``save(path, step)`` writing a real checkpoint of the crashed run's algorithm."""
    meta = RunMeta(**load_checkpoint(crashed / "checkpoints" / LATEST)["meta"])
    algo = build_algorithm(meta, torch.device("cpu"))
    return lambda path, step: save_checkpoint(path, algo, meta, step, [], torch.Generator())


def test_a_crash_at_any_rename_of_a_save_keeps_a_good_checkpoint(crashed, tmp_path, monkeypatch):
    """Kill the save before each of its renames in turn: a verified checkpoint always remains,
    the newest one intact is resumed, and the next save repairs the pair."""
    save = _saver(crashed)
    replace, calls = os.replace, []

    def counting(src, dst):
        calls.append(dst)
        return replace(src, dst)

    monkeypatch.setattr(ckpt.os, "replace", counting)
    save(tmp_path / "count" / LATEST, 1)
    save(tmp_path / "count" / LATEST, 2)
    n_renames = len(calls) - 2  # the first save has nothing to rotate (2 renames)
    monkeypatch.setattr(ckpt.os, "replace", replace)
    for crash_at in range(n_renames):
        ckpts = tmp_path / f"crash{crash_at}"
        save(ckpts / LATEST, 1)
        save(ckpts / LATEST, 2)
        count = iter(range(n_renames))

        def crashing(src, dst, crash_at=crash_at, count=count):
            if next(count) == crash_at:
                raise KeyboardInterrupt("killed mid-save")
            return replace(src, dst)

        monkeypatch.setattr(ckpt.os, "replace", crashing)
        with pytest.raises(KeyboardInterrupt):
            save(ckpts / LATEST, 3)
        monkeypatch.setattr(ckpt.os, "replace", replace)
        state, path = load_resumable(ckpts)
        assert state["step"] == 2, (crash_at, path)  # step 3 was never complete
        assert not list(ckpts.glob("*.tmp"))
        save(ckpts / LATEST, 4)
        assert load_checkpoint(ckpts / LATEST)["step"] == 4
        assert load_checkpoint(ckpts / PREVIOUS)["step"] in (1, 2)


def test_a_damaged_latest_is_not_rotated_over_the_good_previous(crashed, tmp_path):
    save, ckpts = _saver(crashed), tmp_path / "ckpts"
    save(ckpts / LATEST, 1)
    save(ckpts / LATEST, 2)
    damage(ckpts / LATEST, "flipped")
    save(ckpts / LATEST, 3)
    assert load_checkpoint(ckpts / PREVIOUS)["step"] == 1
    assert load_checkpoint(ckpts / LATEST)["step"] == 3


def test_temporary_files_are_unique_per_writer(tmp_path):
    path = tmp_path / LATEST
    assert temporary_path(path) != temporary_path(path)
    assert str(os.getpid()) in temporary_path(path).name


# --- one writer per run directory -----------------------------------------------------------


def _hold_lock(run_dir: Path) -> subprocess.Popen:
    """A process holding ``run_dir``'s lock until killed."""
    code = (
        "import sys, time; from disa_iql.train.lock import RunLock; "
        "RunLock(sys.argv[1]).acquire(); print('locked', flush=True); time.sleep(600)"
    )
    args = [sys.executable, "-c", code, str(run_dir)]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


@pytest.mark.slow  # a second process; the in-process lock tests below are the fast check
def test_a_second_writer_is_refused_and_a_dead_holder_taken_over(tiny_dataset, tmp_path, capsys):
    run_dir = tmp_path / "run"
    holder = _hold_lock(run_dir)
    try:
        with pytest.raises(ConfigError, match=rf"in use by .*pid {holder.pid} on host ") as info:
            run(compose_train(tiny_dataset, "experiment.steps=50", algo="bc"), run_dir)
        assert "hydra.run.dir" in str(info.value) and str(run_dir / LOCK_FILE) in str(info.value)
        assert sorted(p.name for p in run_dir.iterdir()) == [LOCK_FILE]  # nothing written
    finally:
        holder.kill()  # SIGKILL: the lock file stays, the kernel drops its lock
        holder.wait()
    capsys.readouterr()
    results = run(compose_train(tiny_dataset, "experiment.steps=50", algo="bc"), run_dir)
    out = capsys.readouterr().out
    assert f"taking over the stale lock {run_dir / LOCK_FILE} of pid {holder.pid}" in out
    assert results["steps"] == 50 and not (run_dir / LOCK_FILE).exists()


def test_lock_in_process_refuses_then_releases(tmp_path):
    with RunLock(tmp_path):
        holder = read_json(tmp_path / LOCK_FILE)
        assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
        with pytest.raises(ConfigError, match=f"pid {os.getpid()}"):
            RunLock(tmp_path).acquire()
    assert not (tmp_path / LOCK_FILE).exists()
    with RunLock(tmp_path):  # free again
        pass


def test_stale_lock_of_a_dead_pid_is_taken_over(tmp_path, capsys):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = {"pid": dead.pid, "host": socket.gethostname(), "started": 0}
    (tmp_path / LOCK_FILE).write_text(json.dumps(stale))
    with RunLock(tmp_path):
        assert read_json(tmp_path / LOCK_FILE)["pid"] == os.getpid()
    out = capsys.readouterr().out
    assert f"taking over the stale lock {tmp_path / LOCK_FILE} of pid {dead.pid}" in out
    assert "no longer running" in out


def test_another_config_is_refused_before_anything_is_written(tiny_dataset, tmp_path):
    """No checkpoint yet (crashed at step 10): config.json alone identifies the run."""
    with pytest.raises(SimulatedFailure):
        run(compose_train(tiny_dataset, "experiment.fail_at_step=10", algo="iql"), tmp_path)
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    other = compose_train(tiny_dataset, "seed=1", "algo.expectile=0.8", algo="iql")
    with pytest.raises(ConfigError, match=r"algo.expectile: 0.7 -> 0.8, seed: 0 -> 1"):
        run(other, tmp_path)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


# --- names that become directories ----------------------------------------------------------


@pytest.mark.parametrize("name", ["../escape", "a/b", "..", "", " ", "a\\b", "/abs"])
def test_check_name_refuses_paths(name):
    with pytest.raises(ConfigError, match="task.name=.*not a valid name"):
        check_name("task.name", name)


@pytest.mark.parametrize("name", ["in_dist", "ood-v2.1", "laptop"])
def test_check_name_accepts_names(name):
    assert check_name("experiment.name", name) == name


@pytest.mark.parametrize("key", ["task.name", "experiment.name"])
def test_run_refuses_a_name_leaving_the_run_tree(tiny_dataset, tmp_path, key):
    with pytest.raises(ConfigError, match=rf"{key}='../escape'"):
        run(compose_train(tiny_dataset, f"{key}=../escape", algo="bc"), tmp_path / "runs" / "x")
    assert not any(tmp_path.iterdir())
