"""Fault injection on the Minari export / import (issue 27: defects 4, 5 and the Minari items
of 9): a foreign env's dataset, actions outside the recorded bounds, a SIGKILL or a full disk
during an export, a broken export, malformed ids; each is one expected error naming the
problem and the fix, and nothing half-written is ever published."""

from __future__ import annotations

import errno
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from data_helpers import edit_metadata, writable_copy

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

import gymnasium as gym  # noqa: E402
from gymnasium.envs.registration import EnvSpec  # noqa: E402

from disa_iql.data import DatasetError, minari_io, open_dataset  # noqa: E402
from disa_iql.data.__main__ import main as data_main  # noqa: E402
from disa_iql.data.layout import DatasetExistsError  # noqa: E402
from disa_iql.data.minari_io import export_minari, import_minari, minari_root  # noqa: E402
from disa_iql.data.validate import sha256_file  # noqa: E402
from disa_iql.data.writer import partial_dirs  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATASET_ID = "soft-snake/faults-v0"


def one_line_error(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    """Run the data CLI on ``argv``; assert exit status 2 and a single ``error: ...`` line,
    returned."""
    with pytest.raises(SystemExit) as exit_info:
        data_main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2, err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


def dataset_path(root: Path, dataset_id: str) -> Path:
    with minari_root(root):
        from minari.storage import get_dataset_path

        return get_dataset_path(dataset_id)


def listed(root: Path) -> list[str]:
    """The ids ``minari.list_local_datasets`` finds under ``root``."""
    with minari_root(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return list(minari.list_local_datasets())


# ---------------------------------------------------------------- defect 4: a foreign env


class FakeEnv(gym.Env):
    """An env of SoftSnake-v0's shapes (paper mode) recorded as ``Fake-v0``, actions in
    [-5, 5]."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (11,), np.float32)
    action_space = gym.spaces.Box(-5.0, 5.0, (5,), np.float32)

    def __init__(self, env_id: str = "Fake-v0") -> None:
        self.spec = EnvSpec(env_id, entry_point="fake_envs:FakeEnv")


def fake_dataset(
    root: Path,
    dataset_id: str,
    env_id: str = "Fake-v0",
    low: float = -5.0,
    high: float = 5.0,
    goal: tuple[float, float] | None = None,
    goal_infos: np.ndarray | None = None,
) -> None:
    """Two 6-step episodes of ``FakeEnv`` (recorded as ``env_id``): random observations,
    actions uniform in [low, high]; ``goal``: the first observations' (dx, dy);
    ``goal_infos``: infos ``goal`` [7, 2] of each episode (default: no infos)."""
    rng = np.random.default_rng(0)
    from minari.data_collector import EpisodeBuffer

    episodes = []
    for index in range(2):
        obs = rng.normal(size=(7, 11)).astype(np.float32)
        if goal is not None:
            obs[0, :2] = goal
        episodes.append(
            EpisodeBuffer(
                id=index,
                observations=obs,
                actions=rng.uniform(low, high, size=(6, 5)).astype(np.float32),
                rewards=rng.normal(size=6),
                terminations=np.array([0, 0, 0, 0, 0, 1], bool),
                truncations=np.zeros(6, bool),
                infos=None if goal_infos is None else {"goal": goal_infos},
            )
        )
    with minari_root(root), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        minari.create_dataset_from_buffers(dataset_id, episodes, env=FakeEnv(env_id))


def test_import_refuses_a_foreign_envs_dataset(tmp_path, capsys, monkeypatch):
    """Defect 4: Fake-v0, actions in [-5, 5], no goal infos, SoftSnake-v0's shapes imported
    as action mode 'paper' with bounds [0, 1]. Now: the env id, then (with the id accepted
    explicitly) the actions and the goals are checked; nothing is written."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    fake_dataset(tmp_path, "other/fake-v0")
    out = tmp_path / "out"
    argv = ["import-minari", "other/fake-v0", "--out", str(out), "--root", str(tmp_path)]
    err = one_line_error(argv, capsys)
    assert "was recorded on 'Fake-v0', not 'SoftSnake-v0'" in err and "--env-id Fake-v0" in err
    with pytest.raises(DatasetError, match=r"episode 0: actions from .* leave the bounds"):
        import_minari("other/fake-v0", out, tmp_path, env_id="Fake-v0")

    fake_dataset(tmp_path, "other/goals-v0", low=0.0, high=1.0, goal=(2.0, 0.0))  # actions fit
    with pytest.raises(DatasetError, match="the goal .first observation's dx, dy. .* outside"):
        import_minari("other/goals-v0", out, tmp_path, env_id="Fake-v0")

    infos = np.tile(np.float32([0.5, 0.0]), (7, 1))  # goal infos that the observations deny
    fake_dataset(tmp_path, "other/infos-v0", low=0.0, high=1.0, goal=(0.0, 0.6), goal_infos=infos)
    with pytest.raises(DatasetError, match="infos/goal .* differs from the first observation"):
        import_minari("other/infos-v0", out, tmp_path, env_id="Fake-v0")
    assert not out.exists() and partial_dirs(out) == []

    agreeing = np.tile(np.float32([0.0, 0.6]), (7, 1))
    fake_dataset(tmp_path, "other/ok-v0", low=0.0, high=1.0, goal=(0.0, 0.6), goal_infos=agreeing)
    back = import_minari("other/ok-v0", out, tmp_path, env_id="Fake-v0")  # explicitly accepted
    assert back.metadata["minari"]["env_id"] == "Fake-v0" and len(back) == 12


def test_open_dataset_refuses_actions_outside_the_recorded_bounds(tiny_dataset, tmp_path):
    """Defect 4: ``open_dataset`` never checked actions against the bounds of metadata.json.
    An action of 5 in row 3 (checksum updated, so only the contents tell)."""
    ds = writable_copy(tiny_dataset, tmp_path / "ds")
    action = np.memmap(ds / "action.memmap", dtype=np.float32, mode="r+").reshape(-1, 5)
    action[3, 0] = 5.0
    action.flush()
    del action
    digest = sha256_file(ds / "action.memmap")
    edit_metadata(ds, lambda m: m["arrays"]["action"].__setitem__("sha256", digest))
    with pytest.raises(DatasetError, match=r"action.memmap: actions .* leave the bounds") as err:
        open_dataset(ds)
    assert "(first at row 3)" in str(err.value) and "normalization.action_low" in str(err.value)
    assert len(open_dataset(tiny_dataset)) > 0  # the intact dataset opens


# ---------------------------------------------------------------- defect 5: killed export

KILL_DURING_EXPORT = """
import os, signal, sys
from disa_iql.data import minari_io
real = minari_io._episode_buffers
def killing(data, stop):
    for index, episode in enumerate(real(data, stop)):
        if index == 10:  # ten episodes are in main_data.hdf5
            os.kill(os.getpid(), signal.SIGKILL)
        yield episode
minari_io._episode_buffers = killing
minari_io.export_minari({dataset!r}, {dataset_id!r}, {root!r})
"""


@pytest.mark.slow  # a Python subprocess importing torch and Minari: seconds
def test_sigkill_during_export_publishes_nothing(tiny_dataset, tmp_path):
    """Defect 5: a SIGKILL during export-minari left a truncated main_data.hdf5 that Minari
    listed, that import read as a raw OSError and that blocked re-export to the id for good.
    Now the killed export leaves only its hidden staging directory, which the next export
    deletes."""
    root = tmp_path / "root"
    code = KILL_DURING_EXPORT.format(
        dataset=str(tiny_dataset), dataset_id=DATASET_ID, root=str(root)
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == -9, proc.stderr[-2000:]
    path = dataset_path(root, DATASET_ID)
    assert not path.exists() and len(partial_dirs(path)) == 1  # the killed export's staging
    assert DATASET_ID not in listed(root)
    with pytest.raises(DatasetError, match="no Minari dataset 'soft-snake/faults-v0'"):
        import_minari(DATASET_ID, tmp_path / "back", root)

    assert export_minari(tiny_dataset, DATASET_ID, root) == path  # not blocked; cleans up
    assert partial_dirs(path) == [] and sorted(p.name for p in path.parent.iterdir()) == [
        "faults-v0",
        "namespace_metadata.json",
    ]
    assert listed(root) == [DATASET_ID]
    back = import_minari(DATASET_ID, tmp_path / "back", root)
    assert torch.equal(back.data.get("action"), open_dataset(tiny_dataset).data.get("action"))


def test_a_broken_export_is_reported_and_replaced_with_overwrite(
    tiny_dataset, tmp_path, capsys, monkeypatch
):
    """Defect 5: an export left unfinished (by an older version, or damaged since: here its
    main_data.hdf5 cut to half) is reported as broken, naming the path and --overwrite, by
    import and export; --overwrite replaces it."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    root = tmp_path / "root"
    path = export_minari(tiny_dataset, DATASET_ID, root)
    h5 = path / "data" / "main_data.hdf5"
    h5.write_bytes(h5.read_bytes()[: h5.stat().st_size // 2])
    back = tmp_path / "back"
    err = one_line_error(
        ["import-minari", DATASET_ID, "--out", str(back), "--root", str(root)], capsys
    )
    assert f"{path}: the Minari dataset {DATASET_ID!r} is broken" in err and "--overwrite" in err
    export = ["export-minari", str(tiny_dataset), "--id", DATASET_ID, "--root", str(root)]
    err = one_line_error(export, capsys)
    assert "there is broken" in err and "re-export with --overwrite" in err
    data_main([*export, "--overwrite"])
    assert "exported" in capsys.readouterr().out
    assert import_minari(DATASET_ID, back, root).n_episodes == open_dataset(tiny_dataset).n_episodes
    assert partial_dirs(path) == []


#: what h5py raises when a flush meets a full disk (h5py 3.16 on a full tmpfs, shortened)
H5PY_DISK_FULL = RuntimeError(
    "Disable slist on flush dest failure failed (file write failed: time = Mon Dec 21 14:04:49 "
    "2026\n, filename = '/x/main_data.hdf5', file descriptor = 4, errno = 28, error message = "
    "'No space left on device', buf = 0x56240e532dc0, total write size = 13536)"
)


@pytest.mark.parametrize(
    "error", [OSError(errno.ENOSPC, "No space left on device"), H5PY_DISK_FULL], ids=["os", "h5py"]
)
def test_disk_full_during_export_is_one_line_and_publishes_nothing(
    tiny_dataset, tmp_path, capsys, monkeypatch, error
):
    """ENOSPC while Minari writes the episodes: one line, nothing at the dataset's path, no
    staging left, and the id stays free."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    real = minari_io._episode_buffers

    def filling(data, stop):
        for index, episode in enumerate(real(data, stop)):
            if index == 10:
                raise error
            yield episode

    monkeypatch.setattr(minari_io, "_episode_buffers", filling)
    root = tmp_path / "root"
    err = one_line_error(
        ["export-minari", str(tiny_dataset), "--id", DATASET_ID, "--root", str(root)], capsys
    )
    assert f"cannot write the Minari dataset {DATASET_ID!r} under {root}: No space left" in err
    assert "nothing was published" in err
    path = dataset_path(root, DATASET_ID)
    assert not path.exists() and partial_dirs(path) == [] and listed(root) == []


# ---------------------------------------------------------------- defect 9: one-line errors


def test_export_id_without_version_is_one_line(tiny_dataset, tmp_path, capsys, monkeypatch):
    """Defect 9: ``--id badid`` (no -v<version>) gave a raw TypeError traceback."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    argv = ["export-minari", str(tiny_dataset), "--id", "badid", "--root", str(tmp_path)]
    err = one_line_error(argv, capsys)
    assert "'badid' is malformed" in err and "-v<version>" in err
    assert list(tmp_path.iterdir()) == []  # refused before anything is made
    argv = ["import-minari", "badid", "--out", str(tmp_path / "x"), "--root", str(tmp_path)]
    assert "'badid' is malformed" in one_line_error(argv, capsys)
    assert not (tmp_path / "x").exists()


def test_import_error_names_the_cli_flags(tiny_dataset, tmp_path, capsys, monkeypatch):
    """Defect 9: an import onto an existing dataset suggested ``overwrite=True`` (Hydra's
    spelling) where the CLI flag is ``--overwrite``; onto a non-dataset, ``out_dir=...``."""
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    root = tmp_path / "root"
    export_minari(tiny_dataset, DATASET_ID, root)
    taken = writable_copy(tiny_dataset, tmp_path / "taken")
    argv = ["import-minari", DATASET_ID, "--out", str(taken), "--root", str(root)]
    err = one_line_error(argv, capsys)
    assert "already exists; delete it or pass --overwrite" in err and "Hydra" not in err
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "mine.txt").write_text("mine")
    argv = ["import-minari", DATASET_ID, "--out", str(tmp_path / "notes"), "--root", str(root)]
    err = one_line_error([*argv, "--overwrite"], capsys)
    assert "it is not a dataset" in err and "import elsewhere (--out DIR)" in err
    assert "out_dir" not in err and (tmp_path / "notes" / "mine.txt").read_text() == "mine"


def test_export_overwrite_replaces_only_a_minari_dataset(tiny_dataset, tmp_path):
    root = tmp_path / "root"
    path = export_minari(tiny_dataset, DATASET_ID, root)
    with pytest.raises(DatasetExistsError, match="already exists; pass --overwrite"):
        export_minari(tiny_dataset, DATASET_ID, root)
    assert export_minari(tiny_dataset, DATASET_ID, root, overwrite=True) == path
    assert listed(root) == [DATASET_ID] and partial_dirs(path) == []
    (path / "mine.txt").write_text("mine")
    with pytest.raises(DatasetExistsError, match="refusing to overwrite it, it is not a Minari"):
        export_minari(tiny_dataset, DATASET_ID, root, overwrite=True)
    assert (path / "mine.txt").read_text() == "mine" and partial_dirs(path) == []
