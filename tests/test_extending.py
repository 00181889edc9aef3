"""docs/extending.md's plugin package, written from the doc's own code blocks to a directory
outside the repository, selected on the command line of the real apps (the training app in
this process, and in subprocesses as a user runs it in the slow tier)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from cli_helpers import IN_PROCESS, SUBPROCESS, plugin_loaded, registry_state, run_module

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "extending.md"
BLOCK = re.compile(r"<!-- file: (?P<path>\S+) -->\n```python\n(?P<code>.*?)```", re.S)


def write_plugin(where: Path, doc: Path = DOC) -> dict[str, str]:
    """The ``<!-- file: ... -->`` python blocks of ``doc`` as files under ``where``."""
    files = {m["path"]: m["code"] for m in BLOCK.finditer(doc.read_text())}
    for rel, code in files.items():
        (where / rel).parent.mkdir(parents=True, exist_ok=True)
        (where / rel).write_text(code)
    return files


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory) -> Path:
    """The directory holding the doc's package ``my_zoo``."""
    where = tmp_path_factory.mktemp("user_code")
    files = write_plugin(where)
    assert {
        "my_zoo/__init__.py",
        "my_zoo/penalty.py",
        "my_zoo/td3.py",
        "my_zoo/tasks.py",
    } <= set(files)
    return where


@pytest.fixture(scope="module")
def plugin_env(plugin_dir) -> dict[str, str]:
    """The environment of a subprocess app that loads ``my_zoo``."""
    path = os.pathsep.join([str(plugin_dir), str(ROOT), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, "DISA_IQL_PLUGINS": "my_zoo", "WANDB_SILENT": "true"}


def _run(args: list[str], env: dict[str, str], cwd: Path) -> str:
    proc = subprocess.run(
        [sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=900
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    return output


#: a few seconds per run: tiny nets, few steps and goals, short evaluation episodes
COMMON = [
    "experiment=smoke",
    "experiment.steps=40",
    "experiment.batch_size=32",
    "experiment.log_interval=20",
    "experiment.eval_interval=20",
    "experiment.eval_goals=4",
    "experiment.final_eval_goals=6",
    "experiment.eval_max_steps=10",
    "experiment.progress=false",
    "algo.hidden_sizes=[32,32]",
    "logger=csv",
]


# SUBPROCESS (slow): the same command as a user runs it, the plugin imported by the new
# process from DISA_IQL_PLUGINS and PYTHONPATH; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_user_algorithm_and_task_train_from_the_command_line(
    plugin_dir, plugin_env, tiny_dataset, tmp_path, capsys, monkeypatch, in_process
):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "algo=td3",
        "task=ood_unseen",
        f"task.dataset={tiny_dataset}",
        *COMMON,
        "task.goal_region=full",
        f"hydra.sweep.dir={sweep}",
    ]
    if in_process:  # joblib's launcher runs a single job at a time in this process
        with plugin_loaded(plugin_dir, "my_zoo", monkeypatch):
            result = run_module(
                "disa_iql.train",
                [*args, "hydra.launcher.n_jobs=1"],
                capsys,
                cwd=tmp_path,
                env={"WANDB_SILENT": "true"},
            )
        assert result.code == 0, result.output[-4000:]
    else:
        _run(["-m", "disa_iql.train", *args], plugin_env, tmp_path)
    td3 = json.loads((sweep / "ood_unseen" / "td3_seed0" / "results.json").read_text())
    assert td3["algo"] == "td3" and td3["penalty"] is None and td3["steps"] == 40
    assert "loss_actor" in td3["final_losses"] and "loss_qvalue" in td3["final_losses"]
    # the task's own evaluation settings: right-half goals, all inside the (full) data region
    assert "seen_success_rate" in td3["metrics"] and "unseen_success_rate" not in td3["metrics"]
    config = json.loads((sweep / "ood_unseen" / "td3_seed0" / "config.json").read_text())
    assert config["task"]["eval_goal_region"] == "right" and config["algo"]["policy_noise"] == 0.2
    assert "alpha" not in config["algo"]  # plain TD3: no BC term (the built-in td3_bc's)


def _names(repo: dict, prefix: str = "") -> set[str]:
    """Every config path of a ConfigStore repository (``task/ood_unseen.yaml``, ...)."""
    names = set()
    for key, value in repo.items():
        names |= _names(value, f"{prefix}{key}/") if isinstance(value, dict) else {prefix + key}
    return names


def test_a_plugin_loaded_in_process_leaves_no_registration_behind(plugin_dir, monkeypatch):
    """What the in-process run above registers is gone afterwards: no other test of the
    worker sees the plugin's algorithm, penalty, task or modules."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import MissingConfigException
    from omegaconf import OmegaConf

    from disa_iql.algorithms import ALGORITHMS
    from disa_iql.penalties import PENALTY_REGISTRY
    from disa_iql.train.app import CONFIG_DIR

    before = registry_state()
    plugin = {"algo/td3.yaml", "penalty/inverse_count.yaml", "task/ood_unseen.yaml"}
    assert not plugin & _names(before["config_store"])
    with plugin_loaded(plugin_dir, "my_zoo", monkeypatch):
        during = registry_state()
        assert "td3" in ALGORITHMS and "inverse_count" in PENALTY_REGISTRY
        assert plugin <= _names(during["config_store"])
        assert {"my_zoo", "my_zoo.td3"} <= set(sys.modules)
    after = registry_state()
    assert after["algorithms"] == before["algorithms"]
    assert after["penalties"] == before["penalties"]
    assert _names(after["config_store"]) == _names(before["config_store"])
    assert not any(m == "my_zoo" or m.startswith("my_zoo.") for m in sys.modules)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        for override in ("algo=td3", "task=ood_unseen"):
            with pytest.raises(MissingConfigException, match="Could not find"):
                compose("train", [override])
        # the penalty group is optional: an unknown penalty leaves algo.penalty unset
        assert OmegaConf.is_missing(compose("train", ["penalty=inverse_count"]).algo, "penalty")


@pytest.mark.slow  # another run of the same plugin path as the test above
def test_user_penalty_trains_from_the_command_line(plugin_env, tiny_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    _run(
        [
            "-m",
            "disa_iql.train",
            "-m",
            "algo=disa_iql",
            "penalty=inverse_count",
            "algo.penalty.c=2.0",
            "task=in_dist",
            f"task.dataset={tiny_dataset}",
            *COMMON,
            f"hydra.sweep.dir={sweep}",
        ],
        plugin_env,
        tmp_path,
    )
    disa = sweep / "in_dist" / "disa_iql_inverse_count_seed0"
    results = json.loads((disa / "results.json").read_text())
    assert results["penalty"] == "inverse_count"
    assert json.loads((disa / "config.json").read_text())["algo"]["penalty"]["c"] == 2.0
    rows = json.loads((disa / "metrics.json").read_text())
    assert any(r.get("penalty", 0) > 0 for r in rows)  # the user's P reached the loss


@pytest.mark.slow  # a smoke reproduction; the command-line runs above are the fast check
def test_user_algorithm_and_penalty_appear_in_the_smoke_report(plugin_env, tmp_path):
    args = [
        "-m",
        "disa_iql.reproduce",
        "profile=smoke",
        "profile.algos=[bc,td3,disa_iql]",
        "profile.penalty=inverse_count",
        "profile.seeds=[0]",
        f"profile.data_dir={tmp_path / 'data'}",
        f"runs_dir={tmp_path / 'runs'}",
        f"profile.results_dir={tmp_path / 'results'}",
        "n_jobs=2",
    ]
    output = _run(args, plugin_env, tmp_path)
    assert "algo=bc,td3" in output and "algo=disa_iql penalty=inverse_count" in output
    report = (tmp_path / "results" / "tables" / "REPORT.md").read_text()
    for title in ("Table I:", "Table II:"):
        table = report.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]
        header = next(ln for ln in table.splitlines() if ln.startswith("| "))
        assert [c.strip() for c in header.split("|")[2:-1]] == ["BC", "DiSA-IQL", "TD3"]
        assert "missing" not in table
    runs = tmp_path / "runs" / "ood"
    assert len(list(runs.glob("td3-*_seed0/results.json"))) == 1
    assert len(list(runs.glob("disa_iql_inverse_count-*_seed0/results.json"))) == 1


def test_plugins_come_from_the_variable_and_from_entry_points(tmp_path, monkeypatch):
    from disa_iql.errors import ConfigError
    from disa_iql.plugins import import_plugins, load_plugins, plugin_modules

    dist = tmp_path / "my_zoo_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-zoo-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[disa_iql.plugins]\nmy_zoo = my_zoo_entry_point\n")
    (tmp_path / "my_zoo_entry_point.py").write_text("LOADED = True\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("DISA_IQL_PLUGINS", " json, ,csv ")
    assert plugin_modules() == ["json", "csv", "my_zoo_entry_point"]
    assert load_plugins() == ["json", "csv", "my_zoo_entry_point"]
    assert sys.modules["my_zoo_entry_point"].LOADED
    monkeypatch.setenv("DISA_IQL_PLUGINS", "no_such_zoo_module")
    with pytest.raises(ConfigError, match="'no_such_zoo_module'.*PYTHONPATH"):
        import_plugins()
