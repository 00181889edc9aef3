"""Preprocessing choices: reward maps, time limits and observation standardisation against
hand computations on a real dataset, config validation, and the evaluation policy of a
checkpoint (standardisation applied; checkpoints from before the change load as what they
were, or fail naming what is missing)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException
from tensordict import TensorDict
from train_helpers import compose_train

from disa_iql.data import NormStats, OfflineDataset, Preprocess, normalize_action, open_dataset
from disa_iql.data.normalize import episode_returns
from disa_iql.data.preprocess import RETURN_SPAN, reward_affine
from disa_iql.errors import ConfigError
from disa_iql.train.app import run
from disa_iql.train.checkpoint import (
    LATEST,
    V1_FORMAT,
    RunMeta,
    build_algorithm,
    load_checkpoint,
    load_policy,
)
from disa_iql.train.seed_run import make_buffer


def _batch(ds, preprocess: Preprocess, n: int = 64):
    rb = ds.replay_buffer(n, generator=torch.Generator().manual_seed(0), preprocess=preprocess)
    batch = rb.sample()
    return batch, ds.data[batch["index"]]


def _returns_by_hand(ds) -> list[float]:
    """Each episode's return: a Python sum over its rows, by ``episode`` id."""
    episode, reward = ds.data["episode"].tolist(), ds.data["next", "reward"][:, 0].tolist()
    returns = [0.0] * ds.n_episodes
    for k, r in zip(episode, reward, strict=True):
        returns[k] += r
    return returns


@pytest.mark.parametrize(
    "mode", ["minmax", "scale", "authors", "authors_cql", "return_range", "raw"]
)
def test_reward_modes_by_hand(tiny_dataset, mode):
    ds = open_dataset(tiny_dataset)
    batch, raw = _batch(ds, Preprocess(reward=mode))
    r, lo, hi = raw["next", "reward"], ds.stats.reward_min, ds.stats.reward_max
    returns = _returns_by_hand(ds)
    expected = {
        "minmax": 2 * (r - lo) / (hi - lo) - 1,
        "scale": r / (hi - lo),
        "authors": (r + 1) / 2,
        "authors_cql": r / 50,
        "return_range": r * 1000 / (max(returns) - min(returns)),
        "raw": r,
    }[mode]
    torch.testing.assert_close(batch["next", "reward"], expected)
    low, high = torch.tensor(ds.stats.action_low), torch.tensor(ds.stats.action_high)
    torch.testing.assert_close(batch["action"], normalize_action(raw["action"], low, high))


def test_minmax_spans_the_unit_interval_and_an_empty_range_is_refused():
    scale, loc = reward_affine("minmax", -1.5, 50.0)
    assert -1.5 * scale + loc == pytest.approx(-1) and 50 * scale + loc == pytest.approx(1)
    with pytest.raises(ValueError, match="preprocess.reward=raw"):
        reward_affine("scale", 2.0, 2.0)


def _dataset(rewards: list[list[float]]) -> OfflineDataset:
    """An in-memory dataset of one episode per list of step rewards (done on each last step)."""
    reward = torch.tensor([r for episode in rewards for r in episode]).unsqueeze(-1)
    n = len(reward)
    done = torch.zeros(n, 1, dtype=torch.bool)
    done[torch.tensor([len(e) for e in rewards]).cumsum(0) - 1] = True
    episode = torch.cat([torch.full((len(e),), k) for k, e in enumerate(rewards)])
    data = TensorDict(
        {
            "observation": torch.zeros(n, 2),
            "action": torch.zeros(n, 1),
            "episode": episode,
            "next": {"observation": torch.zeros(n, 2), "reward": reward, "done": done},
        },
        [n],
    )
    stats = NormStats([-1.0], [1.0], float(reward.min()), float(reward.max()), [0.0] * 2, [1.0] * 2)
    return OfflineDataset(Path("in-memory"), {"normalization": stats.to_dict()}, data)


def test_return_range_scales_the_episode_returns_to_span_1000():
    """Three episodes returning 6, -0.5 and 3.5: R_max - R_min = 6.5, every reward times
    1000 / 6.5 (IQL's D4RL normalisation), through ``RewardScaling`` like the other modes."""
    ds = _dataset([[1.0, 2.0, 3.0], [-1.0, 0.5], [4.0, -2.0, 0.0, 1.5]])
    assert episode_returns(ds.data).tolist() == [6.0, -0.5, 3.5]
    assert episode_returns(ds.data[:-1]).tolist() == [6.0, -0.5, 2.0]  # unfinished last one
    assert ds.episode_return_range == (-0.5, 6.0)
    assert RETURN_SPAN == 1000.0
    assert reward_affine("return_range", -2.0, 4.0, (-0.5, 6.0)) == (1000 / 6.5, 0.0)
    transform = ds.normalizer(Preprocess(reward="return_range"))
    assert any(type(part).__name__ == "RewardScaling" for part in transform)
    out = transform(ds.data.clone())
    torch.testing.assert_close(out["next", "reward"], ds.data["next", "reward"] * 1000 / 6.5)
    returns = episode_returns(out)  # after scaling, the returns span 1000
    assert float(returns.max() - returns.min()) == pytest.approx(1000.0, rel=1e-6)


def test_return_range_equals_the_recorded_summary_and_is_the_same_every_time(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    lo, hi = ds.episode_return_range
    summary = ds.metadata["summary"]
    assert (lo, hi) == (summary["return_min"], summary["return_max"])
    returns = _returns_by_hand(ds)
    assert lo == pytest.approx(min(returns)) and hi == pytest.approx(max(returns)) and hi > lo
    assert open_dataset(tiny_dataset).episode_return_range == (lo, hi)


def test_an_empty_return_range_is_refused_naming_the_fix():
    ds = _dataset([[1.0, 2.0], [3.0], [0.5, 0.5, 2.0]])  # every episode returns 3
    with pytest.raises(ConfigError, match="preprocess.reward=return_range") as error:
        ds.normalizer(Preprocess(reward="return_range"))
    assert "preprocess.reward=scale" in str(error.value) and "\n" not in str(error.value)
    with pytest.raises(ConfigError, match="empty"):
        reward_affine("return_range", 0.0, 1.0, (2.0, 2.0))
    ds.normalizer(Preprocess(reward="scale"))  # the other modes do not need the returns


def test_return_range_composes_trains_and_is_recorded(tiny_dataset, tmp_path):
    """``preprocess.reward=return_range`` on the command line: the training buffer samples
    r * 1000 / (R_max - R_min), and the run records the mode in config.json and results.json."""
    keys = ("steps", "log_interval", "eval_interval", "checkpoint_interval")
    short = [f"experiment.{key}={20 if key == 'steps' else 10}" for key in keys]
    cfg = compose_train(tiny_dataset, *short, "preprocess.reward=return_range", algo="iql")
    assert Preprocess.from_config(cfg.preprocess).reward == "return_range"
    ds = open_dataset(tiny_dataset)
    config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    algo = build_algorithm(RunMeta.from_dataset(config, ds), torch.device("cpu"))
    buffer, _ = make_buffer(ds, algo, cfg, torch.device("cpu"), torch.Generator().manual_seed(0))
    batch = buffer.sample()
    lo, hi = ds.episode_return_range
    raw = ds.data["next", "reward"][batch["index"]]
    torch.testing.assert_close(batch["next", "reward"], raw * 1000 / (hi - lo))
    results = run(cfg, tmp_path / "run")
    assert results["preprocess"]["reward"] == "return_range"
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())
    assert recorded["preprocess"]["reward"] == "return_range"


@pytest.mark.parametrize("mode", ["truncation", "terminal"])
def test_time_limit_modes(tiny_dataset, mode):
    ds = open_dataset(tiny_dataset)
    batch, raw = _batch(ds, Preprocess(time_limit=mode), n=512)
    term, trunc = raw["next", "terminated"], raw["next", "truncated"]
    assert trunc.any() and not (term & trunc).any()  # the dataset holds both kinds of ends
    expected = term | trunc if mode == "terminal" else term
    assert torch.equal(batch["next", "terminated"], expected)
    assert torch.equal(batch["next", "done"], raw["next", "done"])


@pytest.mark.parametrize("mode", ["standardize", "raw"])
def test_observation_modes(tiny_dataset, mode):
    ds = open_dataset(tiny_dataset)
    batch, raw = _batch(ds, Preprocess(observation=mode))
    mean, std = torch.tensor(ds.stats.obs_mean), torch.tensor(ds.stats.obs_std)
    for key in ("observation", ("next", "observation")):
        expected = (raw[key] - mean) / std if mode == "standardize" else raw[key]
        torch.testing.assert_close(batch[key], expected.float())
    assert ds.data["observation"].data_ptr() != batch["observation"].data_ptr()


def test_invalid_modes_name_the_valid_ones(tiny_dataset):
    with pytest.raises(ValueError, match="minmax.*return_range"):
        Preprocess(reward="normalised")
    for override in (
        "preprocess.reward=normalised",
        "preprocess.time_limit=bootstrap",
        "algo.policy_head=gaussian",
    ):
        with pytest.raises((ConfigCompositionException, OmegaConfBaseException)):
            compose_train(tiny_dataset, override, algo="iql")


@pytest.fixture(scope="module")
def standardized_run(tiny_dataset, tmp_path_factory):
    """A 20-step IQL run with standardised observations: its run directory."""
    run_dir = tmp_path_factory.mktemp("iql_std")
    keys = ("steps", "log_interval", "eval_interval", "checkpoint_interval")
    short = [f"experiment.{key}={20 if key == 'steps' else 10}" for key in keys]
    cfg = compose_train(tiny_dataset, *short, "preprocess.observation=standardize", algo="iql")
    results = run(cfg, run_dir)
    assert results["preprocess"]["observation"] == "standardize"
    assert results["policy_head"] == "gaussian_tanh_mean"
    return run_dir


def test_evaluation_policy_standardises_raw_observations(standardized_run, tiny_dataset):
    policy, meta, _ = load_policy(standardized_run / "checkpoints" / LATEST, torch.device("cpu"))
    stats = open_dataset(tiny_dataset).stats
    assert meta.obs_mean == stats.obs_mean and meta.obs_std == stats.obs_std
    obs = torch.randn(16, len(stats.obs_mean))
    acted = policy(TensorDict({"observation": obs.clone()}, [16]))["action"]
    scaled = (obs - torch.tensor(stats.obs_mean)) / torch.tensor(stats.obs_std)
    with torch.no_grad():
        unit = policy.actor.module[0](TensorDict({"observation": scaled.float()}, [16]))["loc"]
    low, high = torch.tensor(meta.action_low), torch.tensor(meta.action_high)
    torch.testing.assert_close(acted, low + 0.5 * (unit + 1) * (high - low))


def test_checkpoint_without_its_normaliser_statistics_is_refused(standardized_run, tmp_path):
    state = load_checkpoint(standardized_run / "checkpoints" / LATEST)
    state["meta"]["obs_mean"] = None
    torch.save(state, tmp_path / LATEST)
    with pytest.raises(ValueError, match="obs_mean"):
        load_policy(tmp_path / LATEST, torch.device("cpu"))


def test_v1_checkpoint_loads_as_tanh_normal_on_raw_observations(tiny_dataset, tmp_path):
    """A checkpoint in the pre-change format (no head, no preprocessing, no observation
    statistics) evaluates exactly as the run it came from."""
    keys = ("steps", "log_interval", "eval_interval", "checkpoint_interval")
    short = [f"experiment.{key}={20 if key == 'steps' else 10}" for key in keys]
    v1_settings = [
        "algo.policy_head=tanh_normal",
        "preprocess.observation=raw",
        "preprocess.reward=minmax",
    ]
    run(compose_train(tiny_dataset, *short, *v1_settings, algo="iql"), tmp_path / "run")
    path = tmp_path / "run" / "checkpoints" / LATEST
    policy, _, _ = load_policy(path, torch.device("cpu"))
    state = load_checkpoint(path)
    state["format"] = V1_FORMAT
    del state["meta"]["config"]["algo"]["policy_head"], state["meta"]["config"]["preprocess"]
    del state["meta"]["obs_mean"], state["meta"]["obs_std"]
    torch.save(state, tmp_path / "v1.pt")
    old, meta, _ = load_policy(tmp_path / "v1.pt", torch.device("cpu"))
    assert meta.config["algo"]["policy_head"] == "tanh_normal"
    assert meta.config["preprocess"]["observation"] == "raw"
    obs = TensorDict({"observation": torch.randn(8, 11)}, [8])
    assert torch.equal(old(obs.clone())["action"], policy(obs.clone())["action"])


def test_runs_recorded_before_algo_penalty_load_resume_and_are_reused(tiny_dataset, tmp_path):
    """A run directory of the layout before the penalty moved into ``algo`` (top-level
    ``penalty``, ``algo.batch_size``): its checkpoint evaluates as before, a restart with
    today's config continues it, and a finished one is reused, not retrained."""
    import json

    keys = ("steps", "log_interval", "eval_interval", "checkpoint_interval")
    short = [f"experiment.{key}={20 if key == 'steps' else 10}" for key in keys]
    cfg = compose_train(tiny_dataset, *short, "penalty=tv", algo="disa_iql")
    run(cfg, tmp_path / "run")
    path = tmp_path / "run" / "checkpoints" / LATEST
    policy, _, _ = load_policy(path, torch.device("cpu"))

    def old_layout(config: dict) -> dict:
        algo = {**config["algo"], "batch_size": 32}
        return {**config, "penalty": algo.pop("penalty"), "algo": algo}

    state = load_checkpoint(path)
    state["meta"]["config"] = old_layout(state["meta"]["config"])
    torch.save(state, tmp_path / "old.pt")  # no sidecar: loads unverified, as old files do
    old, meta, _ = load_policy(tmp_path / "old.pt", torch.device("cpu"))
    assert meta.config["algo"]["penalty"]["name"] == "tv" and "penalty" not in meta.config
    obs = TensorDict({"observation": torch.randn(8, 11)}, [8])
    assert torch.equal(old(obs.clone())["action"], policy(obs.clone())["action"])

    config_file = tmp_path / "run" / "config.json"
    config_file.write_text(json.dumps(old_layout(json.loads(config_file.read_text()))))
    results = run(cfg, tmp_path / "run")  # the same run: kept, not refused or retrained
    assert results["steps"] == 20
