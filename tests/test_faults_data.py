"""Fault injection on datasets (issue 13): each probe fails with an expected error naming the
problem, and no fault loses data (what was on disk before is byte-identical afterwards)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli
from data_helpers import edit_metadata, make_tiny_dataset, writable_copy
from hydra import compose, initialize_config_dir

from disa_iql.data import DatasetError, open_dataset
from disa_iql.data import writer as writer_module
from disa_iql.data.app import CONFIG_DIR, run
from disa_iql.data.info import main as info_main
from disa_iql.data.layout import DatasetExistsError
from disa_iql.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
#: a dataset written over another where only the write matters, not its contents (a second
#: instead of six for the tiny dataset)
SMALL = {"n_episodes": 8, "max_steps": 10}


def snapshot(root: Path) -> dict[str, bytes | None]:
    """Every entry under ``root``: file bytes (``None`` for a directory, link target for links)."""
    out: dict[str, bytes | None] = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink():
            out[rel] = os.readlink(p).encode()
        else:
            out[rel] = None if p.is_dir() else p.read_bytes()
    return out


# ---------------------------------------------------------------- metadata.json is not trusted


def _norm(key: str, value):
    return lambda m: m["normalization"].__setitem__(key, value)


def _shorter(path: Path, nbytes: bool) -> None:
    """Cut the dataset to its first 16 episodes in metadata.json and tensordict's meta.json."""
    episode = np.fromfile(path / "episode.memmap", dtype=np.int64)
    n = int((episode < 16).sum())
    for meta_file in (path / "meta.json", path / "next" / "meta.json"):
        td_meta = json.loads(meta_file.read_text())
        for entry in td_meta.values():
            if isinstance(entry, dict) and "shape" in entry:
                entry["shape"][0] = n
        td_meta["shape"] = [n]
        meta_file.write_text(json.dumps(td_meta))

    def edit(meta: dict) -> None:
        meta.update(n_transitions=n, n_episodes=16)
        for entry in meta["arrays"].values():
            old = entry["shape"][0]
            entry["shape"][0] = n
            if nbytes:
                entry["nbytes"] = entry["nbytes"] // old * n

    edit_metadata(path, edit)


def _write(text: str):
    return lambda p: (p / "metadata.json").write_text(text)


def _edit(edit):
    return lambda p: edit_metadata(p, edit)


METADATA_FAULTS = {
    "reward_max == reward_min": (
        _edit(lambda m: _norm("reward_max", m["normalization"]["reward_min"])(m)),
        "reward_min must be < reward_max",
    ),
    "action_low 5 (>= action_high)": (
        _edit(_norm("action_low", [5.0] * 5)),
        "action_low must be < action_high",
    ),
    "action_high outside the env bounds": (
        _edit(_norm("action_high", [2.0] * 5)),
        "lie outside the env's",
    ),
    "1-element action_low": (
        _edit(_norm("action_low", [0.0])),
        r"normalization.action_low = \[0.0\], expected a list of 5 finite numbers",
    ),
    "obs_mean of the wrong size": (
        _edit(_norm("obs_mean", [0.0] * 3)),
        "normalization.obs_mean = .* expected a list of 11",
    ),
    "reward_min NaN": (_edit(_norm("reward_min", float("nan"))), "reward_min = nan"),
    "obs_std inf": (_edit(_norm("obs_std", [float("inf")] * 11)), "obs_std = .*finite"),
    "reward range narrower than the data": (
        _edit(lambda m: _norm("reward_max", m["normalization"]["reward_min"] + 1e-3)(m)),
        r"reward.memmap: rewards in .* lie outside the range",
    ),
    "act_dim of another action mode": (
        _edit(lambda m: m["env"].update(action_mode="two_bias")),
        "act_dim = 5, but action mode 'two_bias' has 3",
    ),
    "consistent shorter length": (
        lambda p: _shorter(p, nbytes=False),
        r"observation.memmap: metadata.json records nbytes \d+ .* is \d+ bytes",
    ),
    "consistent shorter length and nbytes": (
        lambda p: _shorter(p, nbytes=True),
        r"observation.memmap: \d+ bytes, expected \d+ .* for shape \[\d+, 11\]",
    ),
    "absolute file entry": (
        _edit(lambda m: m["arrays"]["goal"].update(file="/etc/hostname")),
        "arrays.goal.file = '/etc/hostname' must be a relative path inside",
    ),
    "../ file entry": (
        _edit(lambda m: m["arrays"]["goal"].update(file="../elsewhere/goal.memmap")),
        "arrays.goal.file = '../elsewhere/goal.memmap' must be a relative path inside",
    ),
    "file entry linking outside": (
        lambda p: (p / "goal.memmap").unlink() or (p / "goal.memmap").symlink_to(p.parent / "x"),
        "links outside the dataset directory",
    ),
    "no normalization": (_edit(lambda m: m.pop("normalization")), "'normalization' is missing"),
    "no normalization.obs_std": (
        _edit(lambda m: m["normalization"].pop("obs_std")),
        "normalization.obs_std is missing",
    ),
    "no sha256": (_edit(lambda m: m["arrays"]["goal"].pop("sha256")), "arrays.goal.sha256 is"),
    "array entry not an object": (
        _edit(lambda m: m["arrays"].update(goal=[1])),
        "arrays.goal is not a JSON object",
    ),
    "n_transitions a string": (
        _edit(lambda m: m.update(n_transitions="604")),
        "n_transitions = '604', expected a positive integer",
    ),
    "JSON list": (_write("[1, 2]"), "holds a JSON list, expected an object"),
    "JSON null": (_write("null"), "holds a JSON null, expected an object"),
}


@pytest.mark.parametrize("name", list(METADATA_FAULTS))
def test_untrusted_metadata_is_refused(tiny_dataset, tmp_path, name):
    corrupt, message = METADATA_FAULTS[name]
    copy = writable_copy(tiny_dataset, tmp_path / "copy")
    (tmp_path / "x").write_bytes(b"\0" * 4096)  # a target outside the dataset
    before = snapshot(tiny_dataset)
    corrupt(copy)
    with pytest.raises(DatasetError, match=message) as err:
        open_dataset(copy, checksums=False)
    assert str(copy) in str(err.value)
    assert snapshot(tiny_dataset) == before


# ---------------------------------------------------------------- overwrite=true and names


def _notes_dir(target: Path, _dataset: Path) -> None:
    target.mkdir()
    (target / "notes.txt").write_text("my notes")


def _dataset_with_notes(target: Path, dataset: Path) -> None:
    writable_copy(dataset, target)
    (target / "notes.txt").write_text("my notes")


def _dataset_with_subdir(target: Path, dataset: Path) -> None:
    writable_copy(dataset, target)
    (target / "next" / "extra").mkdir()


def _foreign_metadata(target: Path, _dataset: Path) -> None:
    target.mkdir()
    (target / "metadata.json").write_text(json.dumps({"format": "something-else"}))


def _plain_file(target: Path, _dataset: Path) -> None:
    target.write_text("not a directory")


def _link_to_dataset(target: Path, dataset: Path) -> None:
    writable_copy(dataset, target.parent / "elsewhere")
    target.symlink_to(target.parent / "elsewhere")


OVERWRITE_FAULTS = {
    "directory with notes.txt": (_notes_dir, "not a dataset .no readable metadata.json"),
    "dataset with notes.txt": (_dataset_with_notes, "notes.txt, which is not a dataset file"),
    "dataset with extra dir": (_dataset_with_subdir, "extra, which is not a dataset file"),
    "another format": (_foreign_metadata, "is not of format"),
    "plain file": (_plain_file, "not a directory"),
    "symbolic link": (_link_to_dataset, "a symbolic link"),
}


@pytest.mark.parametrize("name", list(OVERWRITE_FAULTS))
def test_overwrite_refuses_what_is_not_a_dataset(tiny_dataset, tmp_path, name):
    prepare, message = OVERWRITE_FAULTS[name]
    root = tmp_path / "root"
    root.mkdir()
    prepare(root / "ds", tiny_dataset)
    before = snapshot(root)
    with pytest.raises(DatasetExistsError, match=message) as err:
        make_tiny_dataset(root / "ds", overwrite=True)
    assert str(root / "ds") in str(err.value) and isinstance(err.value, DatasetError)
    assert snapshot(root) == before


def _config(out_dir: Path, *overrides: str):
    source = [] if any(o.startswith("behavior_source=") for o in overrides) else ["scripted"]
    settings = [
        *(f"behavior_source={s}" for s in source),
        "dataset.n_episodes=8",
        "dataset.max_steps=10",
        "num_envs=4",
        "progress=false",
        "overwrite=true",
        f"out_dir={out_dir}",
    ]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="datasets", overrides=[*settings, *overrides])


NAME_FAULTS = {
    "../ escapes out_dir": ("dataset.name=../sibling", "dataset.name='../sibling' is not a valid"),
    "..": ("dataset.name=..", "dataset.name='..' is not a valid"),
    ".": ("dataset.name=.", "dataset.name='.' is not a valid"),
    "empty": ("dataset.name=''", "dataset.name='' is not a valid"),
    "separator": ("dataset.name=a/b", "dataset.name='a/b' is not a valid"),
    "absolute": ("dataset.name=/tmp/x", "dataset.name='/tmp/x' is not a valid"),
    "hidden": ("dataset.name=.in_dist", "dataset.name='.in_dist' is not a valid"),
    "null": ("dataset.name=null", "dataset.name=None is not a valid"),
    "negative noise": ("noise.std=-1", "noise.std=-1: must be a number >= 0"),
    "zero episodes": ("dataset.n_episodes=0", "dataset.n_episodes=0: must be a positive"),
    "unknown goal region": ("dataset.goal_region=top", "dataset.goal_region='top': must be"),
    "missing checkpoint": (
        "behavior_source=checkpoint",
        "behavior.checkpoint=.*no_checkpoint: no behaviour checkpoint .*behavior_source=scripted",
    ),
}


@pytest.mark.parametrize("name", list(NAME_FAULTS))
def test_generate_config_faults(tmp_path, name):
    override, message = NAME_FAULTS[name]
    out = tmp_path / "out"
    (tmp_path / "sibling").mkdir(parents=True)
    (tmp_path / "sibling" / "keep.txt").write_text("keep")
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    extra = [f"behavior.checkpoint={tmp_path}/no_checkpoint"] if "checkpoint" in override else []
    cfg = _config(out, override, *extra)
    before = snapshot(tmp_path)
    with pytest.raises(ConfigError, match=message):
        run(cfg)
    assert snapshot(tmp_path) == before


def test_overwrite_replaces_a_damaged_dataset(tiny_dataset, tmp_path):
    """A dataset of ours, even corrupted, may still be regenerated with overwrite=True."""
    copy = writable_copy(tiny_dataset, tmp_path / "ds")
    (copy / "action.memmap").write_bytes(b"garbage")
    make_tiny_dataset(copy, overwrite=True, seed=2, **SMALL)
    assert open_dataset(copy).metadata["seed"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


# ---------------------------------------------------------------- the CLIs print one line

CLI_FAULTS = {
    "info: no dataset": (["info", "{tmp}/nope"], "no dataset directory here"),
    "info: JSON list": (["info", "{tmp}/list"], "holds a JSON list"),
    "generate: overwrite notes": (
        ["generate", "overwrite=true", "out_dir={tmp}/out"],
        "refusing to overwrite it, it is not a dataset",
    ),
    "generate: ../ name": (
        ["generate", "overwrite=true", "dataset.name=../sibling", "out_dir={tmp}/out"],
        "dataset.name='../sibling' is not a valid dataset name",
    ),
}


# SUBPROCESS (slow): the same commands in new processes; the in-process runs are the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
@pytest.mark.parametrize("name", list(CLI_FAULTS))
def test_cli_expected_errors_print_one_line(tmp_path, capsys, name, in_process):
    args, message = CLI_FAULTS[name]
    (tmp_path / "out" / "in_dist").mkdir(parents=True)
    (tmp_path / "out" / "in_dist" / "notes.txt").write_text("mine")
    (tmp_path / "sibling").mkdir()
    (tmp_path / "sibling" / "keep.txt").write_text("keep")
    (tmp_path / "list").mkdir()
    (tmp_path / "list" / "metadata.json").write_text("[]")
    before = snapshot(tmp_path)
    hydra = ["behavior_source=scripted", f"hydra.run.dir={tmp_path}/run", "progress=false"]
    argv = [a.format(tmp=tmp_path) for a in args] + (hydra if args[0] == "generate" else [])
    result = run_cli(
        in_process, "disa_iql.data", argv, capsys, cwd=REPO, env={"HYDRA_FULL_ERROR": None}
    )
    lines = result.err.strip().splitlines()
    assert result.code == 2, result.err
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], lines
    after = {k: v for k, v in snapshot(tmp_path).items() if not k.startswith("run")}
    assert after == before


def test_info_debug_shows_the_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        info_main([str(tmp_path / "nope")])
    assert exit_.value.code == 2
    assert capsys.readouterr().err.startswith("error: ")
    with pytest.raises(DatasetError, match="no dataset directory"):
        info_main([str(tmp_path / "nope"), "--debug"])


# ---------------------------------------------------------------- crash-safe publish

KILL_AT_RENAME = """
import os, sys
from pathlib import Path
sys.path.insert(0, {tests!r})
from data_helpers import make_tiny_dataset
from disa_iql.data import writer
calls, real = [], writer._rename
def rename(src, dst):
    calls.append(1)
    if len(calls) == {kill_at}:
        os._exit(9)  # a hard kill: no cleanup runs
    real(src, dst)
writer._rename = rename
make_tiny_dataset(Path({path!r}), overwrite=True, seed=5)
"""


@pytest.mark.slow  # real SIGKILLs; the exception between renames below is the fast check
@pytest.mark.parametrize("kill_at", [2, 3], ids=["between renames", "after second rename"])
def test_kill_during_publish_loses_nothing(tiny_dataset, tmp_path, kill_at):
    ds = writable_copy(tiny_dataset, tmp_path / "ds")
    before = snapshot(ds)
    code = KILL_AT_RENAME.format(tests=str(TESTS), kill_at=kill_at, path=str(ds))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 9, proc.stderr[-2000:]
    leftovers = writer_module.partial_dirs(ds)
    assert len(leftovers) == 1
    if kill_at == 2:  # the old dataset is only in the leftover: the next open moves it back
        assert not ds.exists()
        with pytest.warns(UserWarning, match="restored the dataset"):
            assert open_dataset(ds).metadata["seed"] == 0
        assert snapshot(ds) == before
    else:  # the new dataset is in place
        assert open_dataset(ds).metadata["seed"] == 5
    make_tiny_dataset(ds, overwrite=True, seed=6, **SMALL)  # the next write cleans leftovers up
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]
    assert open_dataset(ds).metadata["seed"] == 6


def test_exception_between_renames_restores_the_old_dataset(tiny_dataset, tmp_path, monkeypatch):
    ds = writable_copy(tiny_dataset, tmp_path / "ds")
    before = snapshot(ds)
    calls, real = [], writer_module._rename

    def failing_rename(src: Path, dst: Path) -> None:
        calls.append(1)
        if len(calls) == 2:
            raise OSError("injected: disk full")
        real(src, dst)

    monkeypatch.setattr(writer_module, "_rename", failing_rename)
    with pytest.raises(OSError, match="injected"):
        make_tiny_dataset(ds, overwrite=True, seed=5, **SMALL)
    assert snapshot(ds) == before
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_leftover_of_an_older_writer_is_restored_then_cleaned(tiny_dataset, tmp_path):
    """A leftover without a lock file (code before this fix): restored if the path is empty,
    deleted by the next writer once it is old."""
    ds = tmp_path / "ds"
    partial = tmp_path / ".ds.partial-abcd1234"
    partial.mkdir()
    writable_copy(tiny_dataset, partial / "replaced")
    before = snapshot(partial / "replaced")
    with pytest.warns(UserWarning, match="restored"):
        open_dataset(ds)
    assert snapshot(ds) == before
    make_tiny_dataset(ds, overwrite=True, seed=1, **SMALL)
    assert partial.exists()  # recent: its writer might still be running
    old = time.time() - 2 * writer_module.UNLOCKED_STALE_S
    os.utime(partial, (old, old))
    make_tiny_dataset(ds, overwrite=True, seed=2, **SMALL)
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]


def test_running_writer_keeps_its_directory(tmp_path):
    first = writer_module.DatasetWriter(tmp_path / "ds")
    with first:
        with writer_module.DatasetWriter(tmp_path / "ds"):
            assert len(writer_module.partial_dirs(tmp_path / "ds")) == 2
        assert first._tmp.is_dir()
    assert list(tmp_path.iterdir()) == []
