"""Each corruption of a dataset on disk is caught on open with an error naming the file."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from data_helpers import edit_metadata, make_tiny_dataset, writable_copy

from disa_iql.data import DatasetError, open_dataset
from disa_iql.data.writer import sha256_file

REPO = Path(__file__).resolve().parents[1]


def _poke(path: Path, key: str, edit) -> None:
    """``edit(array)`` on the memmap of ``key`` in place, then refresh its checksum."""
    meta = json.loads((path / "metadata.json").read_text())
    entry = meta["arrays"][key]
    array = np.memmap(
        path / entry["file"], dtype=entry["dtype"], mode="r+", shape=tuple(entry["shape"])
    )
    edit(array)
    array.flush()
    del array
    edit_metadata(path, lambda m: m["arrays"][key].update(sha256=sha256_file(path / entry["file"])))


def _drop_key(meta: dict) -> None:
    del meta["arrays"]["next/reward"]


def _set_entry(key: str, **values):
    return lambda meta: meta["arrays"][key].update(values)


def _truncate(path: Path) -> None:
    file = path / "observation.memmap"
    file.write_bytes(file.read_bytes()[:-8])


def _flip_byte(path: Path) -> None:
    file = path / "action.memmap"
    data = bytearray(file.read_bytes())
    data[5] ^= 0xFF
    file.write_bytes(bytes(data))


def _tensordict_meta_dtype(path: Path) -> None:
    file = path / "next" / "meta.json"
    meta = json.loads(file.read_text())
    meta["reward"]["dtype"] = "torch.float64"
    file.write_text(json.dumps(meta))


CORRUPTIONS = {
    "no metadata": (lambda p: (p / "metadata.json").unlink(), "metadata.json: missing"),
    "not json": (lambda p: (p / "metadata.json").write_text("{"), "not valid JSON"),
    "no completion marker": (
        lambda p: edit_metadata(p, lambda m: m.update(complete=False)),
        "no completion marker",
    ),
    "key missing in metadata": (lambda p: edit_metadata(p, _drop_key), "'next/reward' is missing"),
    "array file missing": (
        lambda p: (p / "next" / "reward.memmap").unlink(),
        r"reward.memmap: missing \(key 'next/reward'\)",
    ),
    "wrong shape": (
        lambda p: edit_metadata(p, _set_entry("observation", shape=[1, 11])),
        r"observation.memmap: key 'observation' has shape \[1, 11\]",
    ),
    "wrong dtype": (
        lambda p: edit_metadata(p, _set_entry("next/reward", dtype="float64")),
        "reward.memmap: key 'next/reward' has .* dtype float64, expected .* float32",
    ),
    "tensordict meta.json disagrees": (_tensordict_meta_dtype, r"next/meta.json: 'reward'"),
    "truncated file": (_truncate, r"observation.memmap: \d+ bytes, expected \d+ \(truncated"),
    "changed bytes": (_flip_byte, r"action.memmap: content changed .* \(SHA-256"),
    "NaN": (
        lambda p: _poke(p, "observation", lambda a: a.__setitem__((7, 2), np.nan)),
        r"observation.memmap: NaN or inf \(first at row 7\)",
    ),
    "inf": (
        lambda p: _poke(p, "next/reward", lambda a: a.__setitem__((3, 0), np.inf)),
        "reward.memmap: NaN or inf",
    ),
    "done flag lost": (
        lambda p: _poke(p, "next/done", lambda a: a.__setitem__(a[:, 0].nonzero()[0][0], False)),
        "done.memmap: episode boundaries do not line up",
    ),
    "step out of order": (
        lambda p: _poke(p, "step", lambda a: a.__setitem__(2, 5)),
        "step.memmap: episode boundaries do not line up",
    ),
    "episode ids shuffled": (
        lambda p: _poke(p, "episode", lambda a: a.__setitem__(a == 0, 99)),
        "episode.memmap: episode ids are not",
    ),
}


@pytest.mark.parametrize("name", list(CORRUPTIONS))
def test_corrupted_copy_raises_naming_the_file(tiny_dataset, tmp_path, name):
    corrupt, message = CORRUPTIONS[name]
    copy = writable_copy(tiny_dataset, tmp_path / "copy")
    open_dataset(copy)  # the intact copy opens
    corrupt(copy)
    with pytest.raises(DatasetError, match=message) as err:
        open_dataset(copy)
    assert str(copy) in str(err.value)


def test_exception_mid_collection_leaves_nothing(tmp_path, monkeypatch):
    import disa_iql.data.generate as generate

    calls = []
    real_split = generate._split_finished

    def interrupt_second_chunk(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_split(*args, **kwargs)

    monkeypatch.setattr(generate, "_split_finished", interrupt_second_chunk)
    with pytest.raises(KeyboardInterrupt):
        make_tiny_dataset(tmp_path / "ds", chunk_transitions=64)
    assert len(calls) == 2
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its temporary directory


def _ignore_sigint() -> None:
    """As in a job started with ``&`` from a script: SIGINT inherited as ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.slow  # real signals; the exception mid-collection above is the fast check
def test_signals_during_generation(tmp_path):
    """Ctrl-C / SIGTERM remove the partial write; a hard kill leaves one that never opens."""
    cmd = [
        sys.executable,
        "-m",
        "disa_iql.data",
        "generate",
        "behavior_source=scripted",
        "dataset.n_episodes=1000000",
        "dataset.max_steps=20",
        "num_envs=32",
        "chunk_transitions=128",
        "progress=false",
        "hydra.run.dir=" + str(tmp_path / "run"),
    ]
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        out = tmp_path / sig.name
        proc = subprocess.Popen(
            [*cmd, f"out_dir={out}"],
            cwd=REPO,
            stderr=subprocess.PIPE,
            preexec_fn=_ignore_sigint if sig == signal.SIGINT else None,
        )
        try:
            deadline = time.time() + 60
            while not list(out.glob(".in_dist.partial-*/chunks/000001")) and time.time() < deadline:
                time.sleep(0.1)
            assert list(out.glob(".in_dist.partial-*/chunks/000001")), "generation did not start"
            proc.send_signal(sig)
            _, stderr = proc.communicate(timeout=60)
        finally:  # a failed check leaves no generator running
            proc.kill()
            proc.wait()
        assert not (out / "in_dist").exists()
        partial = list(out.glob(".in_dist.partial-*"))
        if sig == signal.SIGKILL:
            assert proc.returncode == -signal.SIGKILL
            assert len(partial) == 1
            with pytest.raises(DatasetError, match="metadata.json: missing"):
                open_dataset(partial[0])
        else:
            assert proc.returncode == 128 + sig, stderr.decode()[-2000:]
            assert f"signal {int(sig)}: generation stopped" in stderr.decode()
            assert partial == [], stderr.decode()[-2000:]
        with pytest.raises(DatasetError, match="no dataset directory"):
            open_dataset(out / "in_dist")


def test_existing_dataset_is_not_overwritten_unless_asked(tiny_dataset, tmp_path):
    copy = writable_copy(tiny_dataset, tmp_path / "ds")
    with pytest.raises(FileExistsError, match="overwrite"):
        make_tiny_dataset(copy)
    make_tiny_dataset(copy, overwrite=True, seed=3)
    assert open_dataset(copy).metadata["seed"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
