"""The ``algo`` and ``penalty`` config groups compose with Hydra and build the algorithms."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import disa_iql.config  # noqa: F401  (registers the schemas)
from disa_iql.algorithms import make_algorithm
from disa_iql.penalties import available_penalties, make_penalty

CONF = str(Path(__file__).resolve().parents[1] / "conf")
ALGOS = ["bc", "cql", "iql", "disa_iql"]
PENALTIES = ["none", "count", "tv", "kl", "chi2", "wasserstein"]


def _compose(*overrides: str):
    # No primary config exists yet: compose the groups directly.
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name=None, overrides=list(overrides))


@pytest.mark.parametrize("algo", ALGOS)
def test_algo_yaml_composes_with_design_defaults(algo):
    cfg = _compose(f"+algo={algo}").algo
    assert cfg.name == algo and list(cfg.hidden_sizes) == [256, 256]
    assert cfg.total_steps == 60_000 and cfg.batch_size == 256
    if algo in ("iql", "disa_iql"):
        assert (cfg.expectile, cfg.temperature, cfg.gamma, cfg.tau) == (0.7, 3.0, 0.99, 0.005)
        assert cfg.lr_actor == cfg.lr_qvalue == cfg.lr_value == 1e-4
        assert cfg.num_qvalue_nets == 2
    if algo == "cql":
        assert (cfg.min_q_weight, cfg.num_random) == (0.5, 50)


@pytest.mark.parametrize("penalty", PENALTIES)
def test_penalty_yaml_composes_and_builds(penalty):
    cfg = _compose("+algo=disa_iql", f"+penalty={penalty}")
    kwargs = OmegaConf.to_container(cfg.penalty)
    built = make_penalty(kwargs.pop("name"), **kwargs)
    assert built.alpha_0 == cfg.penalty.alpha_0
    algo = make_algorithm(OmegaConf.to_container(cfg.algo), 7, 3, cfg.penalty)
    assert type(algo.loss.penalty) is type(built)


def test_every_registered_builtin_has_a_yaml():
    assert set(PENALTIES) <= set(available_penalties())
    assert sorted(p.stem for p in Path(CONF, "penalty").glob("*.yaml")) == sorted(PENALTIES)
    assert _compose("+penalty=count").penalty.alpha_0 == 0.1  # DESIGN.md 4.2


def test_structured_schema_rejects_wrong_types():
    with pytest.raises(ConfigCompositionException, match="expectile"):
        _compose("+algo=iql", "algo.expectile=high")
    assert _compose("+algo=iql", "algo.expectile=0.9").algo.expectile == 0.9
