"""docs/extending.md's plugin package, written from the doc's own code blocks to a directory
outside the repository, selected on the command line of the real apps."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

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
def plugin_env(tmp_path_factory) -> dict[str, str]:
    where = tmp_path_factory.mktemp("user_code")
    files = write_plugin(where)
    assert {
        "my_zoo/__init__.py",
        "my_zoo/penalty.py",
        "my_zoo/td3_bc.py",
        "my_zoo/tasks.py",
    } <= set(files)
    path = os.pathsep.join([str(where), str(ROOT), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, "DISA_IQL_PLUGINS": "my_zoo",
            "WANDB_SILENT": "true"}  # fmt: skip


def _run(args: list[str], env: dict[str, str], cwd: Path) -> str:
    proc = subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=900)  # fmt: skip
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, output[-4000:]
    return output


#: a few seconds per run: tiny nets, few steps and goals
COMMON = [
    "experiment=smoke",
    "experiment.steps=40",
    "experiment.batch_size=32",
    "experiment.log_interval=20",
    "experiment.eval_interval=20",
    "experiment.eval_goals=4",
    "experiment.final_eval_goals=6",
    "experiment.progress=false",
    "algo.hidden_sizes=[32,32]",
    "logger=csv",
]


def test_user_algorithm_and_task_train_from_the_command_line(plugin_env, tiny_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    _run(
        [
            "-m",
            "disa_iql.train",
            "-m",
            "algo=td3_bc",
            "task=ood_unseen",
            f"task.dataset={tiny_dataset}",
            *COMMON,
            "task.goal_region=full",
            f"hydra.sweep.dir={sweep}",
        ],
        plugin_env,
        tmp_path,
    )
    td3 = json.loads((sweep / "ood_unseen" / "td3_bc_seed0" / "results.json").read_text())
    assert td3["algo"] == "td3_bc" and td3["penalty"] is None and td3["steps"] == 40
    assert "loss_actor" in td3["final_losses"] and "loss_qvalue" in td3["final_losses"]
    # the task's own evaluation settings: right-half goals, all inside the (full) data region
    assert "seen_success_rate" in td3["metrics"] and "unseen_success_rate" not in td3["metrics"]
    config = json.loads((sweep / "ood_unseen" / "td3_bc_seed0" / "config.json").read_text())
    assert config["task"]["eval_goal_region"] == "right" and config["algo"]["alpha"] == 2.5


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
    args = ["-m", "disa_iql.reproduce", "profile=smoke", "profile.algos=[bc,td3_bc,disa_iql]",
            "profile.penalty=inverse_count", "profile.seeds=[0]",
            f"profile.data_dir={tmp_path / 'data'}", f"runs_dir={tmp_path / 'runs'}",
            f"profile.results_dir={tmp_path / 'results'}", "n_jobs=2"]  # fmt: skip
    output = _run(args, plugin_env, tmp_path)
    assert "algo=bc,td3_bc" in output and "algo=disa_iql penalty=inverse_count" in output
    report = (tmp_path / "results" / "tables" / "REPORT.md").read_text()
    for title in ("Table I:", "Table II:"):
        table = report.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]
        header = next(ln for ln in table.splitlines() if ln.startswith("| "))
        assert [c.strip() for c in header.split("|")[2:-1]] == ["BC", "DiSA-IQL", "TD3+BC"]
        assert "missing" not in table
    runs = tmp_path / "runs" / "ood"
    assert len(list(runs.glob("td3_bc-*_seed0/results.json"))) == 1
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
