"""``algo=<name>`` and ``penalty=<name>`` compose from the registered dataclasses (through the
real ``conf/train.yaml``) and build the algorithms; the penalty is DiSA-IQL's own."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

import disa_iql.train.config  # noqa: F401  (registers the schemas and resolvers)
from disa_iql.algorithms import ALGORITHMS, make_algorithm, run_tag
from disa_iql.penalties import PENALTY_REGISTRY, available_penalties, make_penalty
from disa_iql.train.config import upgrade_config

CONF = str(Path(__file__).resolve().parents[1] / "conf")
ALGOS = ["bc", "cql", "iql", "disa_iql", "td3_bc"]
PENALTIES = ["none", "count", "tv", "kl", "chi2", "wasserstein", "ensemble"]


def _compose(*overrides: str, hydra: bool = False):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=hydra)


@pytest.mark.parametrize("algo", ALGOS)
def test_algo_composes_with_design_defaults(algo):
    cfg = _compose(f"algo={algo}").algo
    assert cfg.name == algo and list(cfg.hidden_sizes) == [256, 256]
    assert cfg.total_steps == 60_000 and "batch_size" not in cfg  # the experiment's batch
    if algo in ("iql", "disa_iql"):
        assert (cfg.expectile, cfg.temperature, cfg.gamma, cfg.tau) == (0.7, 3.0, 0.99, 0.005)
        assert cfg.lr_actor == cfg.lr_qvalue == cfg.lr_value == 1e-4
        assert cfg.num_qvalue_nets == 2
    if algo == "cql":
        assert (cfg.min_q_weight, cfg.num_random) == (0.5, 50)
    if algo == "td3_bc":  # the paper's
        assert (cfg.alpha, cfg.policy_noise, cfg.noise_clip, cfg.policy_delay) == (2.5, 0.2, 0.5, 2)
        assert cfg.lr_actor == cfg.lr_qvalue == 3e-4
    assert ("penalty" in cfg) == (algo == "disa_iql")


@pytest.mark.parametrize("protocol", ["standard", "authors"])
def test_td3_bc_standardises_observations_by_default(protocol):
    """The paper's preprocessing is TD3+BC's own default (``conf/protocol_algo``), under
    every protocol; the others keep raw observations, and an override still wins."""
    preprocess = _compose("algo=td3_bc", f"protocol={protocol}").preprocess
    assert preprocess.observation.name == "standardize"
    assert _compose("algo=iql", f"protocol={protocol}").preprocess.observation.name == "raw"
    raw = _compose("algo=td3_bc", "preprocess.observation=raw").preprocess
    assert raw.observation.name == "raw"


def test_disa_default_penalty_is_its_dataclass_default():
    cfg = _compose("algo=disa_iql").algo
    assert cfg.penalty.name == "count" and cfg.penalty.alpha_0 == 0.1  # docs/design.md section 5.5
    assert OmegaConf.to_container(cfg.penalty) == OmegaConf.to_container(
        OmegaConf.structured(ALGORITHMS["disa_iql"].config).penalty
    )


def test_the_composed_algo_node_builds_as_its_resolved_dict():
    """``make_algorithm`` takes the composed ``algo`` node itself: its interpolations
    (``total_steps: ${experiment.steps}``) resolved, its typed penalty kept."""
    cfg = _compose("algo=disa_iql", "penalty=tv", "algo.penalty.c=2.0", "experiment.steps=123")
    algo = make_algorithm(cfg.algo, 7, 3)
    assert algo.loss.total_steps == 123 and algo.loss.penalty.config.c == 2.0
    assert type(algo.loss.penalty.config) is PENALTY_REGISTRY["tv"].Config


@pytest.mark.parametrize("penalty", PENALTIES)
def test_penalty_selects_algo_penalty_and_builds(penalty):
    cfg = _compose("algo=disa_iql", f"penalty={penalty}")
    assert "penalty" not in cfg  # not a top-level node: DiSA-IQL's own
    kwargs = OmegaConf.to_container(cfg.algo.penalty)
    built = make_penalty(kwargs.pop("name"), **kwargs)
    assert built.alpha_0 == cfg.algo.penalty.alpha_0
    algo = make_algorithm(OmegaConf.to_container(cfg.algo, resolve=True), 7, 3)
    assert type(algo.loss.penalty) is type(built)
    assert OmegaConf.to_container(cfg.algo.penalty) == OmegaConf.to_container(
        OmegaConf.structured(PENALTY_REGISTRY[penalty].Config)
    )  # each default written once: in the penalty's Config


def test_penalty_overrides_are_typed_and_per_kind():
    cfg = _compose("algo=disa_iql", "penalty=tv", "algo.penalty.c=0.3")
    assert cfg.algo.penalty.c == 0.3 and "num_states" not in cfg.algo.penalty
    with pytest.raises(ConfigCompositionException):
        _compose("algo=disa_iql", "penalty=tv", "algo.penalty.num_states=3")  # count's key


@pytest.mark.parametrize("algo", ["bc", "cql", "iql", "td3_bc"])
def test_a_penalty_for_an_unpenalised_algorithm_fails_at_composition(algo):
    with pytest.raises(ConfigCompositionException, match="penalty"):
        _compose(f"algo={algo}", "penalty=count")


def test_run_dirs_name_the_penalty_of_penalised_algorithms_only():
    def subdir(*overrides):
        return _compose(*overrides, hydra=True).hydra.sweep.subdir

    assert subdir("algo=iql", "task=ood") == "ood/iql_seed0"
    assert subdir("algo=disa_iql", "penalty=tv", "seed=2") == "in_dist/disa_iql_tv_seed2"
    assert run_tag("iql", "count") == "iql" and run_tag("disa_iql", "kl") == "disa_iql_kl"


def test_yaml_variant_extends_a_registered_algorithm():
    cfg = _compose("algo=cql_fast").algo
    assert cfg.name == "cql" and cfg.num_random == 10 and cfg.min_q_weight == 0.5


def test_every_registered_algorithm_and_penalty_is_selectable():
    assert set(PENALTIES) <= set(available_penalties())
    for name in ALGORITHMS:
        assert _compose(f"algo={name}").algo.name == name


def test_structured_schema_rejects_wrong_types():
    with pytest.raises(ConfigCompositionException, match="expectile"):
        _compose("algo=iql", "algo.expectile=high")
    assert _compose("algo=iql", "algo.expectile=0.9").algo.expectile == 0.9


def test_configs_of_the_layout_before_algo_penalty_upgrade():
    old_penalty = {"name": "tv", "alpha_0": 1.0, "c": 0.5}
    old = {"algo": {"name": "disa_iql", "batch_size": 256}, "penalty": old_penalty}
    added = {
        "q_estimate": "min_target",
        "qvalue_fit": "per_member",
        "update_order": "joint",
        "alpha_horizon": None,
    }
    assert upgrade_config(old) == {"algo": {**added, "name": "disa_iql", "penalty": old_penalty}}
    count = {"name": "count", "alpha_0": 0.1, "num_states": 1e6, "log1p": False}
    before_protocol = upgrade_config({"algo": {"name": "disa_iql", "penalty": count}})
    assert before_protocol["algo"]["penalty"] == {**count, "kl_form": False, "unit_counts": False}
    bc = {"algo": {"name": "bc", "batch_size": 256}, "penalty": old_penalty}
    assert upgrade_config(bc) == {"algo": {"name": "bc"}}
    before_precision = {"algo": {"name": "iql"}, "experiment": {"steps": 5}}
    assert upgrade_config(before_precision)["experiment"] == {"precision": "fp32", "steps": 5}
    today = _compose("algo=disa_iql", "experiment.precision=bf16")
    today = OmegaConf.to_container(today, resolve=True, enum_to_str=True)
    assert upgrade_config(today) == today
