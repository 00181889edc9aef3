"""Helpers of the training tests: tiny configs composed from conf/train.yaml, CLI runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from disa_iql.train.app import CONFIG_DIR

#: a few seconds per run on a CPU: tiny nets, few steps, few and short evaluation episodes
TINY_RUN = [
    "device=cpu",  # bit-identical resume is promised on the CPU; test_train_on_cuda uses a GPU
    "logger=csv",
    "algo.hidden_sizes=[32,32]",
    "experiment=smoke",
    "experiment.progress=false",
    "experiment.steps=200",
    "experiment.batch_size=32",
    "experiment.log_interval=50",
    "experiment.eval_interval=100",
    "experiment.eval_goals=8",
    "experiment.final_eval_goals=16",
    "experiment.eval_max_steps=20",
    "experiment.checkpoint_interval=50",
    "experiment.figures=false",  # the PNGs: test_each_algorithm_trains_and_writes_results
]
CQL_FAST = "algo.num_random=4"


def tiny_overrides(dataset: Path, *overrides: str, algo: str = "disa_iql") -> list[str]:
    extra = [CQL_FAST] if algo == "cql" else []
    return [f"task.dataset={dataset}", f"algo={algo}", *TINY_RUN, *extra, *overrides]


def compose_train(dataset: Path, *overrides: str, algo: str = "disa_iql") -> DictConfig:
    """The train config of a tiny run (``task.action_mode`` etc. from ``task=in_dist``)."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("train", overrides=tiny_overrides(dataset, *overrides, algo=algo))


def train_cli(
    args: list[str], cwd: Path, full_error: bool = True, **kwargs: Any
) -> subprocess.Popen:
    """Start ``python -m disa_iql.train ARGS`` in ``cwd`` (stdout/stderr captured);
    ``full_error``: with ``HYDRA_FULL_ERROR=1`` (tracebacks of expected errors too)."""
    env = {**os.environ, "WANDB_SILENT": "true", "HYDRA_FULL_ERROR": "1" if full_error else "0"}
    return subprocess.Popen(
        [sys.executable, "-m", "disa_iql.train", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


def read_json(path: Path) -> Any:
    return json.loads(path.read_text())
