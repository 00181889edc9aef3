"""Preprocessing choices: reward maps, time limits and observation standardisation against
hand computations on a real dataset, config validation, and the evaluation policy of a
checkpoint (standardisation applied; checkpoints from before the change load as what they
were, or fail naming what is missing)."""

from __future__ import annotations

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf.errors import OmegaConfBaseException
from tensordict import TensorDict
from train_helpers import compose_train

from disa_iql.data import Preprocess, normalize_action, open_dataset
from disa_iql.data.preprocess import reward_affine
from disa_iql.train.app import run
from disa_iql.train.checkpoint import (
    LATEST,
    V1_FORMAT,
    load_checkpoint,
    load_policy,
)


def _batch(ds, preprocess: Preprocess, n: int = 64):
    rb = ds.replay_buffer(n, generator=torch.Generator().manual_seed(0), preprocess=preprocess)
    batch = rb.sample()
    return batch, ds.data[batch["index"]]


@pytest.mark.parametrize("mode", ["minmax", "scale", "authors", "raw"])
def test_reward_modes_by_hand(tiny_dataset, mode):
    ds = open_dataset(tiny_dataset)
    batch, raw = _batch(ds, Preprocess(reward=mode))
    r, lo, hi = raw["next", "reward"], ds.stats.reward_min, ds.stats.reward_max
    expected = {
        "minmax": 2 * (r - lo) / (hi - lo) - 1,
        "scale": r / (hi - lo),
        "authors": (r + 1) / 2,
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
    with pytest.raises(ValueError, match="minmax"):
        Preprocess(reward="normalised")
    for override in ("preprocess.reward=normalised", "preprocess.time_limit=bootstrap",
                     "algo.policy_head=gaussian"):  # fmt: skip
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
    v1_settings = ["algo.policy_head=tanh_normal", "preprocess.observation=raw",
                   "preprocess.reward=minmax"]  # fmt: skip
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
