"""Every default is written once: a YAML of ``conf/`` that extends a schema dataclass holds
only what differs from it (the dataclass is where defaults and their comments live)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

import disa_iql.reproduce.config  # noqa: F401  (registers reproduce_schema, profile_schema)
import disa_iql.train.config  # noqa: F401  (train, task, logger, experiment, algo, penalty)
from disa_iql.behavior.config import register_behavior_configs

CONF = Path(__file__).resolve().parents[1] / "conf"
register_behavior_configs()


def _schema(group: str, name: str) -> dict | None:
    """The ConfigStore node ``group/name`` as a container (None: not a stored schema)."""
    node = ConfigStore.instance().repo
    for part in [p for p in group.split("/") if p]:
        node = node.get(part, {})
    entry = node.get(f"{name}.yaml")
    return None if entry is None else OmegaConf.to_container(entry.node, enum_to_str=True)


def _yaml_files() -> list[Path]:
    return sorted(p for p in CONF.rglob("*.yaml") if "hydra" not in p.relative_to(CONF).parts)


@pytest.mark.parametrize("path", _yaml_files(), ids=lambda p: str(p.relative_to(CONF)))
def test_yaml_repeats_no_default_of_the_schema_it_extends(path):
    raw = yaml.safe_load(path.read_text()) or {}
    group = str(path.parent.relative_to(CONF)).replace(".", "")
    parents = [d for d in raw.get("defaults", []) if isinstance(d, str) and d != "_self_"]
    schema = _schema(group, parents[0]) if parents else None
    if schema is None:
        pytest.skip("extends no stored schema")
    repeated = [
        k
        for k, v in raw.items()
        if k not in ("defaults", "hydra") and k in schema and schema[k] == v
    ]
    assert not repeated, f"{path.name} repeats its schema's defaults for {repeated}"


def test_the_check_sees_the_schemas():
    assert _schema("experiment", "experiment_schema")["steps"] == 60_000
    assert _schema("algo", "cql")["num_random"] == 50  # cql_fast.yaml extends the dataclass
