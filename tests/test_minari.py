"""Minari export / import (disa_iql.data.minari_io): round trip, readers, bad spaces, CLI."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import numpy as np
import pytest
import torch

minari = pytest.importorskip("minari")
pytest.importorskip("h5py")

import gymnasium as gym  # noqa: E402
from train_helpers import compose_train  # noqa: E402

from disa_iql.data import open_dataset  # noqa: E402
from disa_iql.data.__main__ import main as data_main  # noqa: E402
from disa_iql.data.minari_io import (  # noqa: E402
    METADATA_KEY,
    NO_ENV,
    export_minari,
    import_minari,
    minari_root,
)
from disa_iql.data.writer import partial_dirs  # noqa: E402
from disa_iql.errors import DatasetError  # noqa: E402

DATASET_ID = "soft-snake/tiny-v0"


@pytest.fixture(scope="module")
def minari_export(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A Minari root holding the tiny dataset exported as ``DATASET_ID``."""
    root = tmp_path_factory.mktemp("minari")
    export_minari(tiny_dataset, DATASET_ID, root)
    return root


def assert_same_data(a, b) -> None:
    """Every stored field equal bit for bit, with the same dtype and shape."""
    assert sorted(a.keys(True, True), key=str) == sorted(b.keys(True, True), key=str)
    for key in a.keys(True, True):
        x, y = a.get(key), b.get(key)
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert torch.equal(x, y), key


def test_round_trip_is_bit_identical(tiny_dataset, minari_export, tmp_path):
    ours = open_dataset(tiny_dataset)
    back = import_minari(DATASET_ID, tmp_path / "back", minari_export)
    assert_same_data(ours.data, back.data)
    assert back.metadata["normalization"] == ours.metadata["normalization"]
    assert back.metadata["behavior"] == ours.metadata["behavior"]
    assert back.metadata["env"] == ours.metadata["env"]
    assert back.metadata["summary"] == ours.metadata["summary"]
    assert back.metadata["minari"]["dataset_id"] == DATASET_ID


def test_minari_load_dataset_reads_the_export(tiny_dataset, minari_export):
    ours = open_dataset(tiny_dataset)
    with minari_root(minari_export):
        mds = minari.load_dataset(DATASET_ID)
    assert mds.total_episodes == ours.n_episodes
    assert mds.total_steps == len(ours)
    env = gym.make("SoftSnake-v0", action_mode=ours.metadata["env"]["action_mode"])
    assert mds.observation_space == env.observation_space
    assert mds.action_space == env.action_space
    assert mds.env_spec.id == "SoftSnake-v0"
    assert mds.env_spec.kwargs["max_steps"] == ours.metadata["env"]["max_steps"]
    meta = mds.storage.metadata[METADATA_KEY]
    assert meta["normalization"] == ours.metadata["normalization"]
    assert meta["behavior"]["sha256"] == ours.metadata["behavior"]["sha256"]
    episode = next(mds.iterate_episodes())
    n = len(episode)
    assert episode.observations.shape == (n + 1, ours.metadata["obs_dim"])
    assert episode.infos["goal"].shape == (n + 1, 2)
    first = ours.data[:n]
    np.testing.assert_array_equal(episode.observations[:-1], first["observation"].numpy())
    np.testing.assert_array_equal(episode.observations[-1], first["next", "observation"][-1])
    assert mds.recover_environment().unwrapped.env.max_steps == ours.metadata["env"]["max_steps"]


def _torchrl_replay(root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """TorchRL reads a local Minari dataset only with ``load_from_local_minari=True``: from
    $MINARI_DATASETS_PATH (no root argument), copied into a memmap under ``root``; without it,
    it downloads (network)."""
    from torchrl.data.datasets.minari_data import MinariExperienceReplay

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return MinariExperienceReplay(
        DATASET_ID, batch_size=8, root=tmp_path, download=False, load_from_local_minari=True
    )


TORCHRL_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "done"),
)


def test_torchrl_minari_experience_replay_reads_the_export_offline(
    tiny_dataset, minari_export, tmp_path, monkeypatch
):
    rb = _torchrl_replay(minari_export, tmp_path, monkeypatch)
    ours, theirs = open_dataset(tiny_dataset).data, rb[:]
    assert len(rb) == len(ours)
    for key in (*TORCHRL_KEYS, ("info", "goal")):
        mine = ours.get("goal" if key == ("info", "goal") else key)
        assert theirs.get(key).shape == mine.shape and theirs.get(key).dtype == mine.dtype, key
    assert rb.sample().batch_size == (8,)


def assert_torchrl_reads_our_values(theirs, tiny_dataset) -> None:
    """``theirs`` (MinariExperienceReplay's rows of our export) holds our dataset's values."""
    ours = open_dataset(tiny_dataset).data
    for key in TORCHRL_KEYS:
        assert torch.equal(theirs.get(key), ours.get(key)), key
    assert torch.equal(theirs.get(("info", "goal")), ours.get("goal"))
    assert torch.equal(theirs.get(("next", "info", "success")), ours.get(("next", "success"))[:, 0])


@pytest.mark.xfail(
    strict=True,
    reason="TorchRL 0.14.1's bug, not our export's: torchrl/data/datasets/minari_data.py line "
    "470, `td_data = td_data.memmap_like(self.data_path_root)`, replaces the arrays it has just "
    "filled in memory by memory maps of their shapes, not contents: every value is zero, for any "
    "Minari dataset (docs/torchrl_minari_zeros.py reproduces it on Pendulum-v1)",
)
def test_torchrl_minari_experience_replay_contents(
    tiny_dataset, minari_export, tmp_path, monkeypatch
):
    assert_torchrl_reads_our_values(
        _torchrl_replay(minari_export, tmp_path, monkeypatch)[:], tiny_dataset
    )


def test_torchrl_reads_our_values_once_its_line_470_copies(
    tiny_dataset, minari_export, tmp_path, monkeypatch
):
    """With ``memmap`` (which copies) in place of that ``memmap_like``, TorchRL's reader
    returns our export's true values: the zeros are its bug alone."""
    from tensordict import TensorDict

    monkeypatch.setattr(
        TensorDict, "memmap_like", lambda self, prefix=None, *args, **kwargs: self.memmap(prefix)
    )
    theirs = _torchrl_replay(minari_export, tmp_path, monkeypatch)[:]
    monkeypatch.undo()
    assert_torchrl_reads_our_values(theirs, tiny_dataset)


def _foreign(
    root: Path,
    dataset_id: str,
    obs_dim: int,
    act_dim: int,
    source=None,
    truncations=(0, 0, 1),
    env=None,
) -> None:
    """A Minari dataset without our metadata or infos (as made by another tool), of the env
    ``env`` (an id; ``None``: no env spec); its episodes are ``source``'s (a Minari dataset) or
    one 3-step episode of the given sizes (random observations, goal (0.5, 0))."""
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    from minari.data_collector import EpisodeBuffer

    if source is None:
        rng = np.random.default_rng(0)
        obs = rng.normal(size=(4, obs_dim)).astype(np.float32)
        obs[0, :2] = (0.5, 0.0)  # the first observation's (dx, dy): a goal in the annulus
        episodes = [
            EpisodeBuffer(
                observations=obs,
                actions=np.zeros((3, act_dim), np.float32),
                rewards=rng.normal(size=3),
                terminations=np.zeros(3, bool),
                truncations=np.array(truncations, bool),
            )
        ]
    else:
        episodes = [
            EpisodeBuffer(
                observations=e.observations,
                actions=e.actions,
                rewards=e.rewards,
                terminations=e.terminations,
                truncations=e.truncations,
            )
            for e in source.iterate_episodes()
        ]
    with minari_root(root), pytest.warns(UserWarning):
        minari.create_dataset_from_buffers(
            dataset_id, episodes, env=env, observation_space=obs_space, action_space=act_space
        )


def test_foreign_dataset_without_infos_gets_goals_from_observations(
    tiny_dataset, minari_export, tmp_path
):
    with minari_root(minari_export):
        source = minari.load_dataset(DATASET_ID)
    _foreign(tmp_path, "other/bare-v0", 11, 5, source, env="SoftSnake-v0")
    back = import_minari("other/bare-v0", tmp_path / "bare", tmp_path)
    ours = open_dataset(tiny_dataset)
    assert_same_data(ours.data, back.data)  # goal = first (dx, dy); success = terminations
    assert back.metadata["normalization"] == ours.metadata["normalization"]
    assert back.metadata["behavior"]["kind"] == "minari"


@pytest.mark.parametrize(
    ("obs_dim", "act_dim", "found", "expected"),
    [(12, 5, "shape (12,)", "(11,)"), (7, 5, "shape (7,)", "(11,)"), (11, 4, "(4,)", "(5,)")],
)
def test_wrong_space_shapes_are_a_dataset_error(tmp_path, obs_dim, act_dim, found, expected):
    _foreign(tmp_path, "other/wrong-v0", obs_dim, act_dim)
    with pytest.raises(DatasetError, match="space has") as err:
        import_minari("other/wrong-v0", tmp_path / "out", tmp_path, env_id=NO_ENV)
    assert found in str(err.value) and expected in str(err.value)
    assert not (tmp_path / "out").exists()


def test_episode_flags_of_a_foreign_dataset(tmp_path):
    _foreign(tmp_path, "other/early-v0", 11, 5, truncations=(0, 1, 0))
    with pytest.raises(DatasetError, match="episode 0: ends at step 1 before its last step 2"):
        import_minari("other/early-v0", tmp_path / "early", tmp_path, env_id=NO_ENV)
    _foreign(tmp_path, "other/cut-v0", 11, 5, truncations=(0, 0, 0))
    data = import_minari("other/cut-v0", tmp_path / "cut", tmp_path, env_id=NO_ENV).data
    assert data.get(("next", "truncated"))[:, 0].tolist() == [False, False, True]  # cut: truncated


def test_cli_export_import_and_one_line_errors(tiny_dataset, tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)
    root = tmp_path / "root"
    data_main(["export-minari", str(tiny_dataset), "--id", "cli/tiny-v0", "--root", str(root)])
    out = capsys.readouterr().out
    n = open_dataset(tiny_dataset).n_episodes
    assert "read back by minari.load_dataset" in out and f"episodes        {n}" in out
    data_main(
        ["import-minari", "cli/tiny-v0", "--out", str(tmp_path / "back"), "--root", str(root)]
    )
    assert "task.dataset=" in capsys.readouterr().out
    assert open_dataset(tmp_path / "back").n_episodes == n
    for argv in (
        ["export-minari", str(tiny_dataset), "--id", "cli/tiny-v0", "--root", str(root)],
        ["export-minari", str(tiny_dataset), "--id", "no version", "--root", str(root)],
        ["import-minari", "cli/missing-v0", "--out", str(tmp_path / "x"), "--root", str(root)],
    ):
        with pytest.raises(SystemExit) as exit_info:
            data_main(argv)
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and err.startswith("error: ") and err.count("\n") == 1


def test_training_runs_on_an_imported_dataset(minari_export, tmp_path):
    from disa_iql.train.app import run

    path = import_minari(DATASET_ID, tmp_path / "imported", minari_export).path
    results = run(compose_train(path, "experiment.steps=20", algo="bc"), tmp_path / "run")
    assert 0 <= results["metrics"]["success_rate"] <= 1


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_export_and_import_and_deletes_the_partial_write(
    tiny_dataset, minari_export, tmp_path, monkeypatch, capsys, sig
):
    """Ctrl-C / SIGTERM during a conversion (a real signal to this process, sent once the
    conversion is under way, with SIGINT ignored as in a job started with ``&``): exit
    128 + signal, a one-line message, and nothing left where the output would be."""
    from disa_iql.data import minari_io

    def signal_once(function):
        def wrapped(*args, **kwargs):
            if not sent:
                sent.append(sig)
                os.kill(os.getpid(), sig)
            return function(*args, **kwargs)

        return wrapped

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        sent: list = []
        monkeypatch.setattr(minari_io, "_episode_rows", signal_once(minari_io._episode_rows))
        with pytest.raises(SystemExit) as stopped:
            import_minari(DATASET_ID, tmp_path / "back", minari_export)
        assert stopped.value.code == 128 + sig and sent
        assert not (tmp_path / "back").exists()
        assert list(tmp_path.iterdir()) == []  # no temporary directory left either

        sent.clear()
        create = minari.create_dataset_from_buffers
        monkeypatch.setattr(minari, "create_dataset_from_buffers", signal_once(create))
        root = tmp_path / "root"
        with pytest.raises(SystemExit) as stopped:
            export_minari(tiny_dataset, "soft-snake/stopped-v0", root)
        assert stopped.value.code == 128 + sig and sent
        with minari_root(root):
            from minari.storage import get_dataset_path

            path = get_dataset_path("soft-snake/stopped-v0")
        assert not path.exists() and partial_dirs(path) == []  # nor its staging directory
        err = capsys.readouterr().err
        assert err.count(f"signal {int(sig)}: conversion stopped, its partial write deleted") == 2
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN  # the caller's handler is back
    finally:
        signal.signal(signal.SIGINT, previous)
