"""The d3rlpy cross-check without d3rlpy: the worker's numpy preprocessing (hand-computed
values, d3rlpy's episode / transition semantics emulated) and the driver's tables."""

from __future__ import annotations

import importlib.util
import sys
from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


worker = _load("d3rlpy_worker")
driver = _load("crosscheck_d3rlpy")


# ----------------------------------------------------------------------------- worker


def _fake(r_min=-0.5, r_max=1.5):
    """3 episodes: 2 steps terminated, 3 steps truncated, 1 step terminated (obs_dim 2)."""
    episode = np.array([0, 0, 1, 1, 1, 2])
    obs = np.arange(12, dtype=np.float32).reshape(6, 2)
    next_obs = obs + 100.0
    terminated = np.array([0, 1, 0, 0, 0, 1], bool)[:, None]
    truncated = np.array([0, 0, 0, 0, 1, 0], bool)[:, None]
    arrays = {
        "observation": obs,
        "action": np.array(
            [[0.5, 0.0], [0.0, 1.0], [1.0, -1.0], [0.25, 0.5], [0.75, -0.5], [0.5, 0.0]], np.float32
        ),
        "episode": episode,
        "next/observation": next_obs,
        "next/reward": np.array([-0.5, 1.5, 0.0, 0.5, 1.0, 0.25], np.float32)[:, None],
        "next/done": terminated | truncated,
        "next/terminated": terminated,
        "next/truncated": truncated,
    }
    metadata = {
        "normalization": {
            "action_low": [0.0, -1.0],
            "action_high": [1.0, 1.0],
            "reward_min": r_min,
            "reward_max": r_max,
            "obs_mean": [1.0, 2.0],
            "obs_std": [2.0, 0.0],
        }
    }
    return metadata, arrays


def _d3rlpy_transitions(data):
    """d3rlpy 2.8.1's ``EpisodeGenerator`` + ``BasicTransitionPicker``, emulated: episodes end
    at ``terminals | timeouts``; an episode that is not terminated has size - 1 transitions;
    the next observation is the next row (zeros after a terminal one)."""
    ends = np.flatnonzero(np.logical_or(data["terminals"], data["timeouts"]))
    out, start = [], 0
    for end in ends:
        rows = np.arange(start, end + 1)
        terminated = bool(data["terminals"][end])
        count = len(rows) if terminated else len(rows) - 1
        for j in range(count):
            i = rows[j]
            last = terminated and j == len(rows) - 1
            nxt = np.zeros_like(data["observations"][i]) if last else data["observations"][i + 1]
            out.append(
                (
                    data["observations"][i],
                    data["actions"][i],
                    data["rewards"][i, 0],
                    nxt,
                    float(last),
                )
            )
        start = end + 1
    return out, len(ends)


def test_unit_actions_by_hand():
    got = worker.unit_actions(
        np.array([[0.5, 0.0], [0.0, 1.0], [1.0, -1.0], [0.25, 0.5]]), [0.0, -1.0], [1.0, 1.0]
    )
    c = 1 - 1e-5
    np.testing.assert_allclose(got, [[0, 0], [-c, c], [c, -c], [-0.5, 0.5]], atol=1e-7)
    assert got.dtype == np.float32


@pytest.mark.parametrize(
    ("mode", "expected"),
    [
        ("minmax", [-1.0, -0.5, 1.0]),
        ("scale", [-0.25, 0.0, 0.75]),
        ("authors", [0.25, 0.5, 1.25]),
        ("raw", [-0.5, 0.0, 1.5]),
    ],
)
def test_reward_modes_by_hand(mode, expected):
    got = worker.transform_reward(np.array([[-0.5], [0.0], [1.5]]), mode, -0.5, 1.5)
    np.testing.assert_allclose(got[:, 0], expected, atol=1e-7)
    assert got.dtype == np.float32 and got.shape == (3, 1)


def test_reward_errors():
    with pytest.raises(ValueError, match="empty"):
        worker.transform_reward(np.zeros(3), "scale", 1.0, 1.0)
    with pytest.raises(ValueError, match="unknown reward mode"):
        worker.transform_reward(np.zeros(3), "zscore", 0.0, 1.0)


def test_standardisation_stats_by_hand():
    metadata, _ = _fake()
    mean, std = worker.observation_stats(metadata)
    np.testing.assert_array_equal(mean, [1.0, 2.0])
    np.testing.assert_array_equal(std, np.array([2.0, 1e-6], np.float32))  # 0 clamped
    np.testing.assert_allclose(
        worker.standardize([[3.0, 2.0], [-1.0, 2.0]], mean, std), [[1.0, 0.0], [-1.0, 0.0]]
    )


def test_truncation_mode_bootstraps_with_an_extra_row():
    metadata, arrays = _fake()
    data = worker.build_arrays(metadata, arrays, "scale", "truncation")
    # one extra row after the truncated episode (rows 2-4), holding its last next observation
    np.testing.assert_array_equal(data["terminals"], [0, 1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(data["timeouts"], [0, 0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(data["real"], [1, 1, 1, 1, 1, 0, 1])
    np.testing.assert_array_equal(data["observations"][5], arrays["next/observation"][4])
    np.testing.assert_array_equal(data["actions"][5], [0, 0])
    np.testing.assert_array_equal(data["episode_lengths"], [2, 3, 1])
    np.testing.assert_allclose(data["rewards"][:, 0], [-0.25, 0.75, 0, 0.25, 0.5, 0, 0.125])
    transitions, n_episodes = _d3rlpy_transitions(data)
    assert n_episodes == 3 and len(transitions) == 6  # every transition kept
    terminal = [t[4] for t in transitions]
    assert terminal == [0, 1, 0, 0, 0, 1]
    # the truncated episode's last transition bootstraps from its true next observation
    np.testing.assert_array_equal(transitions[4][3], arrays["next/observation"][4])
    np.testing.assert_array_equal(transitions[2][3], arrays["observation"][3])


def test_terminal_mode_ends_every_episode():
    metadata, arrays = _fake()
    data = worker.build_arrays(metadata, arrays, "minmax", "terminal")
    np.testing.assert_array_equal(data["terminals"], [0, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(data["timeouts"], np.zeros(6))
    assert data["observations"].shape == (6, 2) and data["real"].all()
    np.testing.assert_allclose(data["rewards"][:, 0], [-1, 1, -0.5, 0, 0.5, -0.25])
    transitions, n_episodes = _d3rlpy_transitions(data)
    assert n_episodes == 3 and [t[4] for t in transitions] == [0, 1, 0, 0, 1, 1]


def test_episode_boundaries_must_match_done():
    metadata, arrays = _fake()
    arrays["episode"] = np.array([0, 0, 0, 1, 1, 2])
    with pytest.raises(ValueError, match="disagrees"):
        worker.build_arrays(metadata, arrays, "raw", "truncation")


@pytest.mark.parametrize("time_limit", ["truncation", "terminal"])
def test_real_dataset_transitions_are_ours(tiny_dataset, time_limit):
    """On a real dataset: d3rlpy's emulated transitions are exactly our rows."""
    metadata, arrays = worker.read_dataset(tiny_dataset)
    data = worker.build_arrays(metadata, arrays, "scale", time_limit)
    transitions, n_episodes = _d3rlpy_transitions(data)
    n = metadata["n_transitions"]
    assert len(transitions) == n and n_episodes == len(np.unique(arrays["episode"]))
    truncated = np.asarray(arrays["next/truncated"])[:, 0]
    assert truncated.any()  # the tiny dataset has both kinds of episode ends
    terminal = np.array([t[4] for t in transitions])
    flags = arrays["next/terminated"] if time_limit == "truncation" else arrays["next/done"]
    np.testing.assert_array_equal(terminal, np.asarray(flags)[:, 0])
    norm = metadata["normalization"]
    obs = np.stack([t[0] for t in transitions])
    np.testing.assert_array_equal(obs, arrays["observation"])
    act = np.stack([t[1] for t in transitions])
    np.testing.assert_array_equal(
        act, worker.unit_actions(arrays["action"], norm["action_low"], norm["action_high"])
    )
    reward = np.array([t[2] for t in transitions])
    span = norm["reward_max"] - norm["reward_min"]
    np.testing.assert_allclose(reward, np.asarray(arrays["next/reward"])[:, 0] / span, rtol=1e-6)
    nxt = np.stack([t[3] for t in transitions])
    live = terminal == 0  # where the target bootstraps, it uses our next observation
    np.testing.assert_array_equal(nxt[live], np.asarray(arrays["next/observation"])[live])


@pytest.mark.parametrize("observation", ["standardize", "raw"])
@pytest.mark.parametrize("reward", ["minmax", "scale", "authors", "raw"])
def test_worker_matches_the_library_preprocessing(tiny_dataset, reward, observation):
    """Same numbers as the training library's replay-buffer transform."""
    preprocess = pytest.importorskip("disa_iql.data.preprocess")
    from disa_iql.data import open_dataset

    ds = open_dataset(tiny_dataset)
    td = ds.data[:64].clone()
    prep = preprocess.Preprocess(observation=observation, reward=reward)
    out = preprocess.preprocess_transform(ds.stats, prep)(td)
    metadata, arrays = worker.read_dataset(tiny_dataset)
    data = worker.build_arrays(metadata, arrays, reward, "terminal")
    mean, std = worker.observation_stats(metadata)
    np.testing.assert_allclose(data["rewards"][:64], out["next", "reward"].numpy(), atol=1e-6)
    np.testing.assert_allclose(data["actions"][:64], out["action"].numpy(), atol=1e-6)
    obs = data["observations"][:64]
    expected = worker.standardize(obs, mean, std) if observation == "standardize" else obs
    np.testing.assert_allclose(expected, out["observation"].numpy(), atol=1e-5)


# ----------------------------------------------------------------------------- driver


def _rec(source, task, algo, seed, success, right=None, left=None):
    metrics = {
        "success_rate": success,
        "average_return": 10.0 * success,
        "average_steps": 100.0 - success,
    }
    if right is not None:
        metrics |= {"right_success_rate": right, "left_success_rate": left}
    return driver.record(source, driver.RunKey(task, algo, seed), metrics, 20000, 400.0)


def _records():
    recs = []
    for seed, (a, b) in enumerate([(0.9, 0.8), (0.7, 0.8), (0.8, 0.8)]):
        recs.append(_rec("ours", "in_dist", "bc", seed, a))
        recs.append(_rec("d3rlpy", "in_dist", "bc", seed, b))
        recs.append(_rec("ours", "ood", "iql", seed, a - 0.1, a - 0.3, a + 0.1))
        recs.append(_rec("d3rlpy", "ood", "iql", seed, b, b - 0.2, b + 0.1))
    recs.append(_rec("d3rlpy", "ood", "cql", 0, 0.5, 0.2, 0.8))
    return recs


def test_summary_and_verdicts():
    summary = driver.summarize(_records(), samples=2000)
    cells = {(e["task"], e["algo"]): e for e in summary}
    assert list(cells) == [("in_dist", "bc"), ("ood", "iql"), ("ood", "cql")]
    bc = cells["in_dist", "bc"]
    assert bc["ours"]["success_rate"]["mean"] == pytest.approx(0.8)
    assert bc["ours"]["seeds"] == [0, 1, 2]
    low, high = bc["ours"]["success_rate"]["low"], bc["ours"]["success_rate"]["high"]
    assert 0.7 - 1e-9 <= low < 0.8 < high <= 0.9 + 1e-9
    assert bc["d3rlpy"]["success_rate"]["low"] == pytest.approx(0.8)  # no spread, no width
    assert bc["ours_ge_d3rlpy"] == "yes"  # 0.8 >= 0.8 (ties count as yes)
    iql = cells["ood", "iql"]
    assert iql["difference"]["mean"] == pytest.approx(-0.1)
    assert iql["difference"]["low"] == pytest.approx(-0.2) and iql["difference"]["high"] <= 0
    assert iql["unseen_difference"]["mean"] == pytest.approx(-0.1)  # 0.4 .. 0.6 vs 0.6
    assert iql["ours_ge_d3rlpy"] == ("tie" if iql["difference"]["high"] >= 0 else "no")
    below = {"mean": -0.1, "low": -0.2, "high": -0.01}
    assert driver.verdict({"difference": below}) == "no"
    assert driver.verdict({"difference": {**below, "high": 0.05}}) == "tie"
    assert cells["ood", "cql"]["ours"] is None and cells["ood", "cql"]["ours_ge_d3rlpy"] == "n/a"
    assert bc["d3rlpy"]["steps_per_second"]["mean"] == pytest.approx(50.0)


def test_markdown_tables():
    text = driver.markdown_tables(driver.summarize(_records(), samples=2000))
    lines = text.splitlines()
    success_rows = [ln for ln in lines if ln.startswith("| in_dist | bc | 3 / 3 |")]
    assert len(success_rows) == 1
    cols = [c.strip() for c in success_rows[0].strip("|").split("|")]
    assert cols[3].startswith("80.0% [") and cols[4] == "80.0% [80.0, 80.0]"
    assert cols[5:9] == ["-"] * 4 and cols[11] == "yes"  # in_dist: no halves
    assert cols[9].startswith("+0.0 [") and cols[10] == "-"  # ours - d3rlpy, points
    ood = [
        c.strip()
        for c in next(ln for ln in lines if ln.startswith("| ood | iql |")).strip("|").split("|")
    ]
    assert ood[3].startswith("70.0%") and ood[5].startswith("50.0%")  # ours, unseen half
    assert ood[6] == "60.0% [60.0, 60.0]" and ood[8] == "90.0% [90.0, 90.0]"
    assert ood[9].startswith("-10.0 [-20.0, ") and ood[11] in ("tie", "no")
    cql = [
        c.strip()
        for c in next(ln for ln in lines if ln.startswith("| ood | cql |")).strip("|").split("|")
    ]
    assert cql[2] == "- / 1" and cql[3] == "-" and cql[9] == "-" and cql[11] == "n/a"
    speed = next(ln for ln in lines if ln.startswith("| in_dist | bc | 8.00 |"))
    assert speed.endswith("| 50.0 | 50.0 |")
    assert driver.fmt_rate(None) == "-" and driver.fmt_num(None) == "-"


def _args(**overrides):
    args = {
        "observation": "standardize",
        "reward": "scale",
        "time_limit": "truncation",
        "steps": 20000,
        "lr": 3e-4,
        "batch_size": 256,
        "cql_actions": 10,
        "data_dir": Path("/data/default"),
    }
    return Namespace(**(args | overrides))


def test_ours_config_mismatch_is_refused(tmp_path):
    good = {
        "preprocess": {"observation": "standardize", "reward": "scale", "time_limit": "truncation"},
        "experiment": {"steps": 20000, "batch_size": 256},
        "algo": {"name": "iql", "lr_actor": 3e-4},
    }
    driver.check_ours_config(good, _args(), tmp_path)
    with pytest.raises(driver.CrosscheckError, match="preprocess"):
        driver.check_ours_config(good, _args(reward="minmax"), tmp_path)
    with pytest.raises(driver.CrosscheckError, match="no 'preprocess' section"):
        driver.check_ours_config(
            {k: v for k, v in good.items() if k != "preprocess"}, _args(), tmp_path
        )
    with pytest.raises(driver.CrosscheckError, match="experiment.steps"):
        driver.check_ours_config(good, _args(steps=300), tmp_path)


def test_ours_commands_and_run_order():
    args = _args(tasks=["ood", "in_dist"], algos=["bc", "iql"], seeds=[0, 1], cql_seeds=[0])
    keys = driver.run_keys(args)
    assert [(k.task, k.algo, k.seed) for k in keys[:3]] == [
        ("ood", "bc", 0),
        ("ood", "bc", 1),
        ("ood", "iql", 0),
    ]
    assert [k.algo for k in keys[-2:]] == ["cql", "cql"] and len(keys) == 10
    main, cql = driver.ours_commands(args, Path("/sweep/laptop"), keys)
    assert main[1:6] == ["-m", "disa_iql.train", "-m", "algo=bc,iql", "task=ood,in_dist"]
    assert "seed=0,1" in main and "hydra.sweep.dir=/sweep/laptop" in main
    for item in (
        "preprocess.observation=standardize",
        "preprocess.reward=scale",
        "preprocess.time_limit=truncation",
        "experiment=laptop",
        "logger=csv",
        "hydra.launcher.n_jobs=1",
    ):
        assert item in main
    assert not any(c.startswith("experiment.steps") for c in main)  # the laptop default
    assert "algo=cql_fast" in cql and "seed=0" in cql
    (short,) = driver.ours_commands(_args(steps=300), Path("/s"), keys[:1])
    assert "experiment.steps=300" in short


def test_torchscript_policy_writes_env_actions(tmp_path):
    net = torch.nn.Sequential(torch.nn.Linear(11, 5), torch.nn.Tanh())
    path = tmp_path / "policy.pt"
    torch.jit.trace(net, torch.zeros(1, 11)).save(str(path))
    low, high = [0.0, 0.0, 0.0, 0.0, -1.0], [1.0, 1.0, 1.0, 1.0, 1.0]
    policy = driver.TorchScriptPolicy(path, low, high)
    obs = torch.randn(7, 11)
    td = policy(TensorDict({"observation": obs}, batch_size=[7]))
    with torch.no_grad():
        unit = net(obs)
    torch.testing.assert_close(td["action"][:, :4], (unit[:, :4] + 1) / 2)
    torch.testing.assert_close(td["action"][:, 4], unit[:, 4])
