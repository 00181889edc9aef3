"""Faults of training runs (issue 27): runs that do not know their data, divergence trained
and checkpointed, orphaned checkpoint temporaries, raw tracebacks for user errors, run
directories that should be refused. One section per defect of the issue."""

from __future__ import annotations

import copy
import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from data_helpers import make_tiny_dataset, writable_copy
from train_helpers import compose_train, read_json, tiny_overrides, train_cli

import disa_iql.train.checkpoint as ckpt
import disa_iql.train.seed_run as seed_run
from disa_iql.errors import CheckpointError, ConfigError, UserError
from disa_iql.runinfo import temporary_path
from disa_iql.train.app import run
from disa_iql.train.checkpoint import (
    LATEST,
    PREVIOUS,
    RunMeta,
    build_algorithm,
    checksum_path,
    load_checkpoint,
    load_policy,
)
from disa_iql.train.config import dataset_identity, dir_name, resolve_device, usable_cores
from disa_iql.train.lock import LOCK_FILE, RunLock
from disa_iql.train.loop import Diverged, SimulatedFailure

#: a BC run of 40 steps, a checkpoint and a loss row every 10, no periodic evaluation, a final
#: one of two short episodes
SHORT = (
    "experiment.steps=40",
    "experiment.checkpoint_interval=10",
    "experiment.log_interval=10",
    "experiment.eval_interval=1000",
    "experiment.eval_goals=2",
    "experiment.final_eval_goals=2",
    "experiment.eval_max_steps=5",
)


def short(dataset: Path, *overrides: str, algo: str = "bc"):
    return compose_train(dataset, *SHORT, *overrides, algo=algo)


@pytest.fixture
def dataset(tiny_dataset, tmp_path) -> Path:
    """A writable copy of the tiny dataset (seed 0), to regenerate in place."""
    return writable_copy(tiny_dataset, tmp_path / "data" / "tiny")


@pytest.fixture(scope="module")
def other_data(tmp_path_factory) -> Path:
    """The tiny dataset generated with another seed (1)."""
    return make_tiny_dataset(tmp_path_factory.mktemp("other") / "tiny", seed=1)


@pytest.fixture
def regenerate(other_data):
    """``regenerate(path)``: the dataset at ``path`` replaced by the seed-1 one, as
    ``generate seed=1 overwrite=true`` replaces it (the directory swapped whole)."""

    def replace(path: Path) -> Path:
        shutil.rmtree(path)
        return writable_copy(other_data, path)

    return replace


def one_line(error: BaseException) -> str:
    message = str(error)
    assert "\n" not in message, message
    return message


# --- 1. a run knows its data -----------------------------------------------------------------


def test_resume_after_regeneration_is_refused_then_retrained(dataset, regenerate, tmp_path, capsys):
    run_dir = tmp_path / "run"
    old = dataset_identity(read_json(dataset / "metadata.json"))
    with pytest.raises(SimulatedFailure):
        run(short(dataset, "experiment.fail_at_step=20"), run_dir)
    assert read_json(run_dir / "config.json")["dataset_identity"] == old
    assert load_checkpoint(run_dir / "checkpoints" / LATEST)["meta"]["dataset"] == old
    new = dataset_identity(read_json(regenerate(dataset) / "metadata.json"))
    assert new["sha256"] != old["sha256"]
    with pytest.raises(ConfigError) as info:
        run(short(dataset), run_dir)
    message = one_line(info.value)
    for part in (
        str(dataset),
        old["sha256"][:12],
        new["sha256"][:12],
        "retrain=true",
        "new run directory",
    ):
        assert part in message
    assert load_checkpoint(run_dir / "checkpoints" / LATEST)["step"] == 20  # untouched
    capsys.readouterr()
    results = run(short(dataset, "retrain=true"), run_dir)
    assert "retrain=true: training" in capsys.readouterr().out
    assert results["resumed_from"] == 0 and results["dataset_identity"] == new
    assert load_checkpoint(run_dir / "checkpoints" / PREVIOUS)["meta"]["dataset"] == new


def test_a_finished_run_of_other_data_is_not_kept(dataset, regenerate, tmp_path):
    run_dir = tmp_path / "run"
    run(short(dataset), run_dir)
    shutil.rmtree(run_dir / "checkpoints")  # as runs restored from results/runs/
    regenerate(dataset)
    with pytest.raises(ConfigError, match="trained on other data"):
        run(short(dataset), run_dir)


def test_a_checkpoint_of_other_data_is_refused(dataset, regenerate, tmp_path):
    """config.json of the new data (a retrain killed before its first checkpoint) but a
    checkpoint of the old: the checkpoint's own record refuses it."""
    run_dir = tmp_path / "run"
    with pytest.raises(SimulatedFailure):
        run(short(dataset, "experiment.fail_at_step=20"), run_dir)
    new = dataset_identity(read_json(regenerate(dataset) / "metadata.json"))
    config = read_json(run_dir / "config.json")
    (run_dir / "config.json").write_text(json.dumps({**config, "dataset_identity": new}))
    with pytest.raises(ConfigError, match=rf"{run_dir / 'checkpoints' / LATEST} is of a run "):
        run(short(dataset), run_dir)


def test_records_without_a_dataset_identity_are_accepted_with_a_note(
    tiny_dataset, tmp_path, capsys
):
    run_dir = tmp_path / "run"
    first = run(short(tiny_dataset), run_dir)
    shutil.rmtree(run_dir / "checkpoints")
    for name in ("config.json", "results.json"):  # as recorded before identities
        record = read_json(run_dir / name)
        del record["dataset_identity"]
        (run_dir / name).write_text(json.dumps(record))
    capsys.readouterr()
    kept = run(short(tiny_dataset), run_dir)
    out = capsys.readouterr().out
    assert "records no dataset identity" in out and "is complete" in out
    assert kept["metrics"] == first["metrics"]


# --- 2. divergence stops the run -------------------------------------------------------------


def _finite(path: Path) -> bool:
    state = load_checkpoint(path)
    return all(t.isfinite().all() for t in state["loss"].values() if t.is_floating_point())


def test_a_nan_loss_stops_training_before_any_checkpoint(tiny_dataset, tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(Diverged) as info:
        run(short(tiny_dataset, "experiment.learning_rate=1e10", algo="iql"), run_dir)
    message = one_line(info.value)
    assert "in_dist_iql_seed0 diverged at step 10: loss_" in message and "= nan" in message
    assert "learning rates actor 1e+10" in message and "experiment.learning_rate" in message
    assert all(_finite(p) for p in (run_dir / "checkpoints").glob("*.pt"))
    assert not (run_dir / "results.json").exists()


def test_a_loss_beyond_the_bound_keeps_the_last_good_checkpoint(tiny_dataset, tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(SimulatedFailure):
        run(short(tiny_dataset, "experiment.fail_at_step=25"), run_dir)
    latest = run_dir / "checkpoints" / LATEST
    before = latest.read_bytes()
    with pytest.raises(Diverged) as info:  # max_loss is a runtime key: the same run resumes
        run(short(tiny_dataset, "experiment.max_loss=1e-9"), run_dir)
    message = one_line(info.value)
    assert "diverged at step 30: loss_bc = " in message
    assert "is beyond experiment.max_loss=1e-09" in message
    assert "last checkpoint (step 20) is kept" in message
    assert latest.read_bytes() == before  # nothing of step 30 was written
    assert all(row["step"] <= 20 for row in read_json(run_dir / "metrics.json"))


def test_a_nan_parameter_is_found(tiny_dataset, tmp_path):
    with pytest.raises(SimulatedFailure):
        run(short(tiny_dataset, "experiment.fail_at_step=10"), tmp_path)
    meta = RunMeta(**load_checkpoint(tmp_path / "checkpoints" / LATEST)["meta"])
    algo = build_algorithm(meta, torch.device("cpu"))
    assert algo.state_finite()
    with torch.no_grad():
        next(algo.loss.parameters())[0].fill_(float("inf"))
    assert not algo.state_finite()


# --- 8. temporaries of killed writers are removed --------------------------------------------


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _temporary_of(path: Path, pid: int) -> Path:
    """A temporary of ``path`` as the writer ``pid`` names it, 4 bytes long."""
    name = temporary_path(path).name.replace(f".{os.getpid()}-", f".{pid}-")
    tmp = path.with_name(name)
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(b"half")
    return tmp


def test_temporaries_of_dead_writers_are_removed_at_start(tiny_dataset, tmp_path, capsys):
    run_dir, dead = tmp_path / "run", _dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        stale = [
            _temporary_of(run_dir / "checkpoints" / name, dead)
            for name in (LATEST, f"{LATEST}.sha256", f"{PREVIOUS}.sha256")
        ]
        stale += [
            _temporary_of(run_dir / "metrics.csv", dead),
            _temporary_of(run_dir / "eval" / "metrics.json", dead),
        ]
        kept = [
            _temporary_of(run_dir / "checkpoints" / LATEST, live.pid),  # a live writer's
            _temporary_of(run_dir / "notes.txt", dead),
        ]  # not an app's file
        capsys.readouterr()
        run(short(tiny_dataset, "experiment.steps=10"), run_dir)
    finally:
        live.kill()
        live.wait()
    assert "removed 5 temporary file(s) of killed runs" in capsys.readouterr().out
    assert not any(p.exists() for p in stale)
    assert all(p.exists() for p in kept)


def test_only_the_lock_holder_removes_temporaries(tmp_path):
    with pytest.raises(RuntimeError, match="lock held"):
        RunLock(tmp_path).remove_stale_temporaries(tmp_path, [LATEST])


# --- 9. every user error is one line ---------------------------------------------------------


@pytest.mark.parametrize("device", ["mps", "xla", "cuda:99"])
def test_an_unusable_device_is_a_config_error(device):
    if device.startswith("cuda") and not torch.cuda.is_available():
        match = "no CUDA GPU"
    else:
        match = "not supported" if device != "cuda:99" else "CUDA GPU\\(s\\)"
    with pytest.raises(ConfigError, match=match) as info:
        resolve_device(device)
    one_line(info.value)


def _with_other_weights(path: Path) -> None:
    """Replace ``path``'s weights by those of wider networks (sidecar rewritten): a
    checkpoint whose config disagrees with its weights."""
    state = load_checkpoint(path)
    meta = RunMeta(**copy.deepcopy(state["meta"]))
    meta.config["algo"]["hidden_sizes"] = [48, 48]
    state["loss"] = build_algorithm(meta, torch.device("cpu")).loss.state_dict()
    torch.save(state, path)
    digest = ckpt._sha256(path.read_bytes())
    checksum_path(path).write_text(f"{digest}  {path.name}\n")


def test_a_checkpoint_whose_weights_disagree_with_its_config(tiny_dataset, tmp_path):
    with pytest.raises(SimulatedFailure):
        run(short(tiny_dataset, "experiment.fail_at_step=10"), tmp_path)
    path = tmp_path / "checkpoints" / LATEST
    _with_other_weights(path)
    with pytest.raises(CheckpointError, match=f"{path} holds weights that do not fit") as info:
        load_policy(path, torch.device("cpu"))
    one_line(info.value)
    with pytest.raises(CheckpointError, match="do not fit") as info:
        run(short(tiny_dataset), tmp_path)  # resuming it
    one_line(info.value)


def _fail_writes(monkeypatch, module, name: str, when, code: int = errno.ENOSPC) -> None:
    """Make ``module.name(path, ...)`` raise ``OSError(code)`` where ``when(path)`` (a
    permission error names the file, as ``open`` does; a full disk at ``write`` none)."""
    original = getattr(module, name)

    def failing(path, *args, **kwargs):
        if when(Path(path)):
            filename = str(path) if code == errno.EACCES else None
            raise OSError(code, os.strerror(code), filename)
        return original(path, *args, **kwargs)

    monkeypatch.setattr(module, name, failing)


def test_a_full_disk_at_a_checkpoint_is_one_line_and_keeps_both(
    tiny_dataset, tmp_path, monkeypatch
):
    run_dir, saved = tmp_path / "run", []
    _fail_writes(
        monkeypatch,
        ckpt,
        "_write_fsynced",
        lambda p: p.name.startswith(f"{LATEST}.") and saved.append(p) is None and len(saved) > 6,
    )  # the 4th checkpoint (two files per save)
    with pytest.raises(UserError) as info:
        run(short(tiny_dataset), run_dir)
    message = one_line(info.value)
    assert f"cannot write the run directory {run_dir}: No space left on device" in message
    ckpts = run_dir / "checkpoints"
    assert load_checkpoint(ckpts / LATEST)["step"] == 30
    assert load_checkpoint(ckpts / PREVIOUS)["step"] == 20
    assert not list(ckpts.glob("*.tmp"))


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES])
def test_a_full_disk_at_the_results_is_one_line(tiny_dataset, tmp_path, monkeypatch, code):
    when = lambda p: p.name == "results.json"  # noqa: E731
    _fail_writes(monkeypatch, seed_run, "write_json", when, code)
    with pytest.raises(UserError, match=os.strerror(code)) as info:
        run(short(tiny_dataset), tmp_path)
    one_line(info.value)
    assert load_checkpoint(tmp_path / "checkpoints" / LATEST)["step"] == 40


@pytest.mark.parametrize("key", ["task.name", "experiment.name"])
def test_a_name_too_long_for_a_directory(tiny_dataset, tmp_path, key):
    with pytest.raises(ConfigError, match=f"{key} is 300 bytes long") as info:
        run(short(tiny_dataset, f"{key}={'a' * 300}"), tmp_path)
    one_line(info.value)


def test_the_run_path_resolver_reports_one_line(capsys, monkeypatch):
    """Hydra resolves hydra.run.dir before the app runs: the resolver reports by itself."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    with pytest.raises(SystemExit) as info:
        dir_name("task.name", "a" * 300)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: task.name is 300 bytes long") and err.count("\n") == 1


def test_a_lock_that_is_a_directory(tiny_dataset, tmp_path):
    (tmp_path / LOCK_FILE).mkdir()
    with pytest.raises(ConfigError, match=f"{tmp_path / LOCK_FILE} is a directory") as info:
        run(short(tiny_dataset), tmp_path)
    one_line(info.value)


@pytest.mark.parametrize(
    ("override", "match"),
    [
        (f"threads={usable_cores() + 1}", "CPU core"),
        ("experiment.eval_goals=3", "eval_goals=3 > experiment.final_eval_goals=2"),
        (f"seed={2**64}", "not a 64-bit seed"),
        ("experiment.batch_size=100000", "larger than dataset"),
        ("experiment.max_loss=0", "max_loss=0.0 is out of range"),
    ],
)
def test_numbers_that_cannot_work_here_are_refused(tiny_dataset, tmp_path, override, match):
    with pytest.raises(ConfigError, match=match) as info:
        run(short(tiny_dataset, override), tmp_path / "run")
    one_line(info.value)
    assert not (tmp_path / "run").exists()


# --- 10. run directories that should be refused ----------------------------------------------


@pytest.mark.parametrize("inside", [False, True], ids=["dataset", "inside_dataset"])
def test_a_dataset_directory_is_not_a_run_directory(dataset, inside):
    before = sorted(p.relative_to(dataset) for p in dataset.rglob("*"))
    run_dir = dataset / "next" if inside else dataset
    with pytest.raises(ConfigError, match=f"is inside the dataset {dataset}") as info:
        run(short(dataset), run_dir)
    one_line(info.value)
    assert sorted(p.relative_to(dataset) for p in dataset.rglob("*")) == before


@pytest.mark.parametrize("key", ["task.name", "experiment.name"])
@pytest.mark.parametrize("name", [".", "..."])
def test_dot_names_are_refused(tiny_dataset, tmp_path, key, name):
    with pytest.raises(ConfigError, match=f"{key}='{name}' is not a valid name"):
        run(short(tiny_dataset, f"{key}={name}"), tmp_path / "run")


@pytest.mark.parametrize(
    "planted", ["config.yaml", "metrics.csv", LOCK_FILE, "eval", f"checkpoints/{LATEST}"]
)
def test_a_symlink_planted_in_the_run_directory_is_not_followed(tiny_dataset, tmp_path, planted):
    target, run_dir = tmp_path / "victim", tmp_path / "run"
    target.write_text("precious")
    link = run_dir / planted
    link.parent.mkdir(parents=True)
    link.symlink_to(target)
    with pytest.raises(ConfigError, match=f"symbolic link in the run directory: {link}"):
        run(short(tiny_dataset), run_dir)
    assert target.read_text() == "precious"


def test_the_lock_is_never_opened_through_a_link(tmp_path):
    (tmp_path / "victim").write_text("precious")
    (tmp_path / LOCK_FILE).symlink_to(tmp_path / "victim")
    with pytest.raises(ConfigError, match="is a symbolic link"):
        RunLock(tmp_path).acquire()
    assert (tmp_path / "victim").read_text() == "precious"


# --- the command line: one line each ---------------------------------------------------------


@pytest.mark.slow
def test_cli_divergence_is_one_line(tiny_dataset, tmp_path):
    args = [
        *tiny_overrides(tiny_dataset, *SHORT, "experiment.learning_rate=1e10", algo="iql"),
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    proc = train_cli(args, tmp_path, full_error=False)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 2, out
    last = out.strip().splitlines()[-1]
    assert last.startswith("error: training of in_dist_iql_seed0 diverged at step 10"), out


@pytest.mark.slow
def test_cli_leaves_a_dataset_given_as_run_directory_as_it_was(dataset, tmp_path):
    """Hydra writes its records into the job's directory before the app runs: refused, the
    app removes them, so ``generate overwrite=true`` can still replace the dataset."""
    before = sorted(p.relative_to(dataset) for p in dataset.rglob("*"))
    args = [*tiny_overrides(dataset, *SHORT, algo="bc"), f"hydra.run.dir={dataset}"]
    proc = train_cli(args, tmp_path, full_error=False)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 2, out
    assert out.strip().splitlines()[-1].startswith(f"error: hydra.run.dir={dataset} is inside")
    assert sorted(p.relative_to(dataset) for p in dataset.rglob("*")) == before
