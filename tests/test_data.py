"""Datasets: layout, reproducibility, read-only reopening, normalisation, sampling, CLI."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli
from data_helpers import make_tiny_dataset, writable_copy
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from disa_iql.data import (
    ACTION_CLIP,
    KEYS,
    ExplorationNoise,
    denormalize_action,
    normalize_action,
    normalize_reward,
    open_dataset,
)
from disa_iql.data.app import CONFIG_DIR, run

REPO = Path(__file__).resolve().parents[1]


def _digests(data: TensorDict) -> dict[str, str]:
    return {
        "/".join(k): hashlib.sha256(data.get(k).contiguous().numpy().tobytes()).hexdigest()
        for k in KEYS
    }


def _keys(data: TensorDict) -> set[tuple[str, ...]]:
    return {k if isinstance(k, tuple) else (k,) for k in data.keys(True, True)}


def test_layout_follows_torchrl_convention(tiny_dataset, tmp_path):
    ds = open_dataset(tiny_dataset)
    data, meta = ds.data, ds.metadata
    n, obs_dim, act_dim = len(data), meta["obs_dim"], meta["act_dim"]
    assert (obs_dim, act_dim) == (11, 5) and ds.n_episodes == 32
    assert _keys(data) == set(KEYS)
    assert data["observation"].shape == data["next", "observation"].shape == (n, obs_dim)
    assert data["action"].shape == (n, act_dim) and data["goal"].shape == (n, 2)
    assert data["episode"].dtype == data["step"].dtype == torch.int64
    for key in ("reward", "done", "terminated", "truncated", "success"):
        assert data["next", key].shape == (n, 1)
    assert data["next", "done"].dtype == torch.bool
    done = data["next", "done"][:, 0]
    assert int(done.sum()) == 32 and bool(done[-1])
    assert (data["step"][done] < 20).all()  # max_steps = 20
    # next/observation is the real next observation, also at done rows
    assert (data["next", "observation"][done].abs().sum(-1) > 0).all()
    # metadata: everything the issue asks for
    for entry in ("env", "behavior", "seed", "n_episodes", "code_version", "normalization"):
        assert entry in meta
    assert meta["env"]["goal_region"] == "full" and meta["behavior"]["kind"] == "scripted"
    # the directory is a plain tensordict memmap (TensorStorage(TensorDict.load_memmap(path)))
    loaded = TensorDict.load_memmap(writable_copy(tiny_dataset, tmp_path / "copy"))
    assert _keys(loaded) == set(KEYS) and (loaded == data).all()


def test_reopened_in_new_process_bit_identical(tiny_dataset):
    code = (
        "import hashlib, json, sys; from disa_iql.data import open_dataset, KEYS; "
        "d = open_dataset(sys.argv[1]).data; "
        "print(json.dumps({'/'.join(k): hashlib.sha256(d.get(k).contiguous().numpy()"
        ".tobytes()).hexdigest() for k in KEYS}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(tiny_dataset)],
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == _digests(
        open_dataset(tiny_dataset).data
    )


def test_generation_is_reproducible(tiny_dataset, tmp_path):
    again = make_tiny_dataset(tmp_path / "again")
    assert _digests(open_dataset(again).data) == _digests(open_dataset(tiny_dataset).data)
    other = make_tiny_dataset(tmp_path / "other", seed=1)
    assert not torch.equal(
        open_dataset(other).data["goal"][:5], open_dataset(again).data["goal"][:5]
    )


def test_reopened_dataset_cannot_be_written_through(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    rb = ds.replay_buffer(batch_size=4)
    batch = ds.data[:4].clone()
    with pytest.raises(PermissionError, match="read-only"):
        rb.extend(batch)
    with pytest.raises(PermissionError, match="read-only"):
        rb.add(batch[0])
    with pytest.raises(PermissionError, match="read-only"):
        rb.storage[0] = batch[0]
    # in-place writes to the mapped arrays stay in this process (copy-on-write)
    before = (tiny_dataset / "observation.memmap").read_bytes()
    rb.storage._storage["observation"][:] = 123.0
    ds.data["next", "reward"].zero_()
    assert (tiny_dataset / "observation.memmap").read_bytes() == before
    fresh = open_dataset(tiny_dataset)  # checksums still match
    assert not (fresh.data["observation"] == 123.0).all()
    # and the files themselves are write-protected
    assert all(not (f.stat().st_mode & 0o222) for f in tiny_dataset.rglob("*.memmap"))


def test_replay_buffer_samples_are_normalised(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    rb = ds.replay_buffer(batch_size=64, generator=torch.Generator().manual_seed(0))
    batch = rb.sample()
    assert batch.batch_size == (64,)
    assert batch["action"].abs().max() <= ACTION_CLIP
    reward = batch["next", "reward"]
    assert reward.min() >= -1 and reward.max() <= 1
    raw = ds.data[batch["index"]]
    stats = ds.stats
    low, high = torch.tensor(stats.action_low), torch.tensor(stats.action_high)
    assert torch.allclose(batch["action"], normalize_action(raw["action"], low, high))
    full = normalize_reward(ds.data["next", "reward"], stats.reward_min, stats.reward_max)
    assert full.min() == -1 and full.max() == 1
    # without normalisation the buffer returns raw rows
    assert torch.equal(ds.replay_buffer(normalize=False)[:3]["action"], ds.data[:3]["action"])


def test_action_normalisation_round_trip():
    low, high = torch.tensor([0.0, 0.0, 0.0, 0.0, -1.0]), torch.ones(5)
    a = low + (high - low) * torch.rand(100, 5, generator=torch.Generator().manual_seed(0))
    unit = normalize_action(a, low, high)
    assert unit.abs().max() <= ACTION_CLIP
    assert torch.allclose(denormalize_action(unit, low, high), a, atol=1e-5)
    assert normalize_action(high, low, high).max() == ACTION_CLIP


def test_exploration_noise_stays_in_spec():
    low, high = torch.tensor([0.0, 0.0, 0.0, 0.0, -1.0]), torch.ones(5)
    a = torch.tensor([[0.0, 1.0, 0.5, 0.0, 1.0]]).expand(1000, 5)
    rng = torch.Generator().manual_seed(0)
    assert torch.equal(ExplorationNoise(std=0.0)(a, low, high, rng), a)
    noisy = ExplorationNoise(std=0.3, epsilon=0.2)(a, low, high, rng)
    assert (noisy >= low).all() and (noisy <= high).all() and not torch.equal(noisy, a)
    with pytest.raises(ValueError):
        ExplorationNoise(std=-1.0)


def test_sample_and_iterate(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    assert ds.sample(16, generator=torch.Generator().manual_seed(0)).batch_size == (16,)
    rows = torch.cat([b["step"] * 10_000 + b["episode"] for b in ds.iterate(50, shuffle=True)])
    assert torch.equal(
        rows.sort().values, (ds.data["step"] * 10_000 + ds.data["episode"]).sort().values
    )
    batches = list(ds.iterate(50))
    assert sum(len(b) for b in batches) == len(ds)
    assert torch.equal(batches[0]["observation"], ds.data["observation"][:50])
    assert ds.sample(8, normalize=True)["action"].abs().max() <= ACTION_CLIP


def test_hydra_app_writes_ood_dataset(tmp_path):
    overrides = [
        "dataset=ood",
        "behavior_source=scripted",
        "dataset.n_episodes=24",
        "dataset.max_steps=15",
        "num_envs=8",
        "progress=false",
        f"out_dir={tmp_path}",
    ]
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(config_name="datasets", overrides=overrides)
    assert cfg.behavior.kind == "scripted" and cfg.dataset.goal_region == "left"
    run(cfg)
    ds = open_dataset(tmp_path / "ood")
    assert ds.n_episodes == 24 and (ds.data["goal"][:, 0] < 0).all()
    assert ds.metadata["env"]["max_steps"] == 15
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        default = compose(config_name="datasets")
    assert default.dataset.n_episodes == 50_000 and default.behavior.kind == "checkpoint"


def test_missing_checkpoint_error_names_the_fix(tmp_path):
    from disa_iql.data import checkpoint_source

    with pytest.raises(FileNotFoundError, match="behavior_source=scripted"):
        checkpoint_source(tmp_path / "nope")


# SUBPROCESS (slow): the same command in a new process; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_generate_cli_writes_a_dataset(tmp_path, capsys, in_process):
    args = [
        "generate",
        "dataset=ood",
        "behavior_source=scripted",
        "dataset.n_episodes=8",
        "dataset.max_steps=10",
        "num_envs=4",
        "progress=false",
        f"out_dir={tmp_path / 'data'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    result = run_cli(in_process, "disa_iql.data", args, capsys, cwd=REPO)
    assert result.code == 0, result.err[-2000:]
    assert f"written to      {tmp_path / 'data' / 'ood'}" in result.out
    ds = open_dataset(tmp_path / "data" / "ood")
    assert ds.n_episodes == 8 and (ds.data["goal"][:, 0] < 0).all()
    assert ds.metadata["behavior"]["kind"] == "scripted"


# SUBPROCESS (slow): the same command in a new process; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_info_cli_prints_summary_and_png(tiny_dataset, tmp_path, capsys, in_process):
    png = tmp_path / "goals.png"
    args = ["info", str(tiny_dataset), "--png", str(png)]
    result = run_cli(in_process, "disa_iql.data", args, capsys, cwd=REPO)
    assert result.code == 0, result.err[-2000:]
    out = result.out
    for word in ("episodes", "transitions", "success rate", "episode length", "return"):
        assert word in out
    assert png.stat().st_size > 1000
