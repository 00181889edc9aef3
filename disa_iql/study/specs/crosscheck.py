"""Cross-check against d3rlpy: its BC and IQL (and CQL, TD3+BC) on our datasets, evaluated by
our evaluator, beside our runs of the same settings (``make crosscheck``).

A two-arm study: ``ours`` is the training app with the preprocessing and schedule asked,
``d3rlpy`` runs ``benchmarks/d3rlpy_worker.py`` under the separate ``.venv-crosscheck``
(d3rlpy is never a dependency of the project), one subprocess per run and one thread each,
into the run store's ``d3rlpy/<dataset>/<algo>-<key>_seed<k>/`` (``result.json``,
``policy.pt``, then ``metrics.json`` from :func:`disa_iql.evaluate.evaluate_policy` on 500
fixed goals). The key hashes the settings and the dataset's name.

``quality`` picks the data of both sides: ``expert`` the profile's datasets (``<task>``),
else the data-quality study's ``<task>-<quality>`` (generated when missing), ours through
that study's own ``task.dataset`` override, so our runs are its runs of those cells, found
by their content address and not trained twice. Observations are ``observation`` on both
sides, except for the algorithms of ``algo_observation`` (TD3+BC: ``standardize``, its
paper's and our default, so ours is the quality study's TD3+BC run). Presets:
``conf/study/crosscheck_*.yaml``; ``study=crosscheck_quality`` is BC, IQL and TD3+BC on the
``medium-replay`` data of ``ood`` and ``quarter``, 3 seeds.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from disa_iql.evaluate import evaluate_policy
from disa_iql.runinfo import write_json
from disa_iql.study import (
    RETURN,
    SEEN,
    STEPS,
    SUCCESS,
    UNSEEN,
    Arm,
    Study,
    StudyOptions,
    register_study,
)
from disa_iql.study.launch import REPO_ROOT, StudyError
from disa_iql.study.records import Run, read_json, seen_unseen
from disa_iql.study.render import md_table
from disa_iql.study.results import Results, format_estimate
from disa_iql.study.runner import Cell, ExternalRunner, register_runner
from disa_iql.study.spec import Context, verdict
from disa_iql.study.specs.quality import (
    QUALITIES,
    dataset_name,
    dataset_overrides,
    generate_missing,
)
from envs.action_scaling import unit_to_action
from envs.goals import RADIUS_RANGE

WORKER = REPO_ROOT / "benchmarks" / "d3rlpy_worker.py"
#: our training app's algo config of each d3rlpy algorithm (CQL: ``algo.num_random``)
OURS_ALGO = {"bc": "bc", "iql": "iql", "cql": "cql_fast", "td3_bc": "td3_bc"}


@dataclass
class CrosscheckOptions(StudyOptions):
    algos: list[str] | None = field(default_factory=lambda: ["bc", "iql"])  # bc iql cql td3_bc
    seeds: list[int] | None = field(default_factory=lambda: [0, 1, 2, 3, 4])
    steps: int = 20000
    lr: float = 3e-4
    batch_size: int = 256
    cql_actions: int = 10
    observation: str = "raw"  # both sides: raw | standardize
    # both sides, per algorithm, over `observation` (TD3+BC: its paper's standardisation)
    algo_observation: dict[str, str] = field(default_factory=lambda: {"td3_bc": "standardize"})
    quality: str = "expert"  # both sides' data: expert (the profile's) | medium | ...
    reward: str = "scale"  # minmax | scale | authors | raw
    time_limit: str = "truncation"  # truncation | terminal
    python: str = ".venv-crosscheck/bin/python"  # the interpreter with d3rlpy


def check_options(o: Any, algos: list[str]) -> None:
    """A one-line ``StudyError`` for an algorithm or a data quality the cross-check lacks."""
    if unknown := [a for a in algos if a not in OURS_ALGO]:
        raise StudyError(f"study.algos: {unknown} not cross-checked; choose from {list(OURS_ALGO)}")
    if o.quality not in QUALITIES:
        raise StudyError(
            f"study.quality={o.quality!r} is not a data quality; use one of {QUALITIES}"
        )


def observation(o: Any, algo: str) -> str:
    """The observation preprocessing of ``algo`` (both sides)."""
    return o.algo_observation.get(algo, o.observation)


def settings(o: Any, algo: str) -> dict[str, Any]:
    """What a d3rlpy run is made of (its key, with the dataset); ``cql_actions`` for CQL
    only."""
    return {
        "algo": algo,
        "steps": o.steps,
        "lr": o.lr,
        "batch_size": o.batch_size,
        "cql_actions": o.cql_actions if algo == "cql" else None,
        "preprocessing": {
            "observation": observation(o, algo),
            "reward": o.reward,
            "time_limit": o.time_limit,
        },
    }


def dataset_dir(ctx: Context, task: str) -> Path:
    """Both sides' dataset of ``task``: ``<data_dir>/<task>`` (``expert``) or
    ``<data_dir>/<task>-<quality>``, absolute."""
    return Path(ctx.profile.data_dir).resolve() / dataset_name(task, ctx.options.quality)


def worker_command(o: Any, cell: Cell, seed: int, dataset: Path, out: Path) -> list[str]:
    """The d3rlpy worker's command line of one run of ``cell`` on ``dataset`` into ``out``."""
    return [
        o.python,
        str(WORKER),
        *("--dataset", str(dataset), "--algo", cell.name, "--seed", str(seed)),
        *("--steps", str(o.steps), "--out", str(out)),
        *("--observation", observation(o, cell.name), "--reward", o.reward),
        *("--time-limit", o.time_limit, "--lr", repr(o.lr), "--batch-size", str(o.batch_size)),
        *("--cql-actions", str(o.cql_actions)),
    ]


class TorchScriptPolicy:
    """A d3rlpy ``save_policy`` TorchScript module (observation -> unit action) as our policy:
    reads ``td["observation"]`` and writes ``td["action"]`` in env units."""

    def __init__(self, path: Path, low: list[float], high: list[float]) -> None:
        self.module = torch.jit.load(str(path), map_location="cpu").eval()
        self.low, self.high = torch.tensor(low), torch.tensor(high)

    @torch.no_grad()
    def __call__(self, td):
        unit = self.module(td.get("observation").to(torch.float32))
        td.set("action", unit_to_action(unit, self.low.to(unit), self.high.to(unit)))
        return td


def task_region(task: str) -> dict[str, Any]:
    """The goal region of ``conf/task/<task>.yaml`` (for the seen / unseen split)."""
    node = OmegaConf.load(REPO_ROOT / "conf" / "task" / f"{task}.yaml")
    return {
        "goal_region": node.get("goal_region", "full"),
        "radius_range": list(node.get("radius_range", [0.3, 0.8])),
    }


def has_unseen(task: str) -> bool:
    """Whether ``task``'s data leaves goals unseen: its region is not the whole annulus."""
    region = task_region(task)
    return region["goal_region"] != "full" or region["radius_range"] != list(RADIUS_RANGE)


@register_runner
class D3rlpyRunner(ExternalRunner):
    name = "d3rlpy"

    @staticmethod
    def key(found: dict[str, Any], dataset: str) -> str:
        """``d3rlpy/<dataset>/<algo>-<hash of the settings and the dataset's name>`` (the
        name under its old field ``task``: an expert dataset's is its task's)."""
        text = json.dumps({**found, "task": dataset}, sort_keys=True)
        digest = hashlib.sha256(text.encode()).hexdigest()[:12]
        return f"d3rlpy/{dataset}/{found['algo']}-{digest}"

    def subdir(self, ctx: Context, cell: Cell) -> str:
        o = ctx.options
        return self.key(settings(o, cell.name), dataset_name(cell.task, o.quality))

    def record_subdir(self, result: dict[str, Any]) -> str:
        """Where a ``result.json`` of the worker belongs (:mod:`disa_iql.study.migrate`)."""
        s = result["settings"]
        found = {
            "algo": result["algo"],
            "steps": result["steps"],
            "lr": s["lr"],
            "batch_size": s["batch_size"],
            "cql_actions": s.get("cql_actions"),
            "preprocessing": result["preprocessing"],
        }
        return self.key(found, result["dataset_name"])

    def read(self, path: Path, seed: int, cell: Cell) -> Run | None:
        if not (path / "result.json").exists() or not (path / "metrics.json").exists():
            return None
        result, evaluation = read_json(path / "result.json"), read_json(path / "metrics.json")
        metrics = seen_unseen(evaluation["metrics"], task_region(cell.task))
        config = {"task": task_region(cell.task), "d3rlpy_version": result["d3rlpy_version"]}
        return Run(seed, path, metrics, [], result["fit_seconds"], config, steps=result["steps"])

    def train(self, ctx: Context, runs: list[tuple[Cell, int, Path]]) -> None:
        o = ctx.options
        if not Path(o.python).exists():
            raise StudyError(
                f"{o.python} not found: `make crosscheck` creates it (python3 -m venv "
                ".venv-crosscheck; pip install torch==2.13.0 d3rlpy==2.8.1)"
            )
        for cell, seed, out in runs:
            dataset = dataset_dir(ctx, cell.task)
            if not (out / "result.json").exists():
                fit(worker_command(o, cell, seed, dataset, out), out)
            evaluate_run(cell, dataset, out)


def fit(cmd: list[str], out: Path) -> None:
    """Run the worker ``cmd`` (one thread) into ``out``, its output in ``out/worker.log``."""
    out.mkdir(parents=True, exist_ok=True)
    print(f"{out.parent.name}/{out.name}: training ({' '.join(cmd)})", flush=True)
    env = os.environ | {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(out / "worker.log", "w") as f:
        code = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
    if code != 0 or not (out / "result.json").exists():
        tail = "\n".join((out / "worker.log").read_text().splitlines()[-15:])
        raise StudyError(f"d3rlpy worker failed ({code}) for {out}:\n{tail}")


def evaluate_run(cell: Cell, dataset: Path, out: Path) -> None:
    """``out/metrics.json``: the exported policy on the 500 fixed goals of our evaluator, the
    actions mapped back with ``dataset``'s action bounds."""
    meta = read_json(dataset / "metadata.json")
    norm, mode = meta["normalization"], meta.get("env", {}).get("action_mode", "paper")
    policy = TorchScriptPolicy(out / "policy.pt", norm["action_low"], norm["action_high"])
    region = task_region(cell.task)
    result = evaluate_policy(
        policy,
        action_mode=mode,
        n_goals=500,
        seen=(region["goal_region"], tuple(region["radius_range"])),
    )
    write_json(out / "metrics.json", {"metrics": result.metrics, "n_goals": 500})


@register_study
class Crosscheck(Study):
    name = "crosscheck"
    title = "Cross-check: ours vs d3rlpy"
    Options = CrosscheckOptions

    def arms(self, ctx: Context) -> list[Arm]:
        o = ctx.options
        check_options(o, ctx.algos)
        ours = (
            *dataset_overrides(o.quality),
            f"preprocess.reward={o.reward}",
            f"preprocess.time_limit={o.time_limit}",
            f"experiment.steps={o.steps}",
            f"experiment.learning_rate={o.lr!r}",
            f"experiment.batch_size={o.batch_size}",
        )
        extra = {"cql": (f"algo.num_random={o.cql_actions}",)}
        only = {
            a: (f"preprocess.observation={observation(o, a)}", *extra.get(a, ())) for a in ctx.algos
        }
        return [
            Arm("ours", ours, algos=tuple(OURS_ALGO[a] for a in ctx.algos), only=only),
            Arm("d3rlpy", algos=tuple(ctx.algos), runner="d3rlpy"),
        ]

    def prepare(self, ctx: Context) -> None:
        check_options(ctx.options, ctx.algos)
        if not ctx.report_only:
            generate_missing(ctx, ctx.options.quality, ctx.tasks)

    def report(self, r: Results) -> list[str]:
        o = r.ctx.options
        pct = [replace(m, unit="") for m in (SUCCESS, UNSEEN, SEEN)]
        head = [
            "task",
            "data",
            "algo",
            "seeds ours / d3rlpy",
            "success ours [95% CI]",
            "success d3rlpy [95% CI]",
            "unseen ours",
            "unseen d3rlpy",
            "seen ours",
            "seen d3rlpy",
            "ours - d3rlpy (points) [95% CI]",
            "unseen: ours - d3rlpy",
            "verdict",
        ]
        rows, speed = [], []
        for c in r.of(arm="ours"):
            d = r.cell("d3rlpy", c.task, c.algo)
            shifted = has_unseen(c.task)
            halves = [r.text(x, m) if shifted else "-" for m in pct[1:] for x in (c, d)]
            diffs = [r.diff(c, d, m) for m in pct[:2]]
            rows.append(
                [
                    c.task,
                    o.quality,
                    c.algo,
                    f"{len(c.runs)} / {len(d.runs)}",
                    r.text(c, pct[0]),
                    r.text(d, pct[0]),
                    *halves,
                    *(format_estimate(e, 1, signed=True) if e else "-" for e in diffs),
                    verdict(diffs[0]),
                ]
            )
            means = [
                f"{e.mean:.{m.decimals}f}" if (e := r.estimate(x, m)) else "-"
                for m in (replace(RETURN, decimals=2), replace(STEPS, decimals=1))
                for x in (c, d)
            ]
            rates = [[run.steps / run.train_s for run in x.runs if run.train_s > 0] for x in (c, d)]
            speed.append(
                [
                    c.task,
                    o.quality,
                    c.algo,
                    *means,
                    *(f"{np.mean(v):.1f}" if v else "-" for v in rates),
                ]
            )
        versions = sorted(
            {run.config["d3rlpy_version"] for x in r.of(arm="d3rlpy") for run in x.runs}
        )
        own = ", ".join(
            f"{a} `{v}`"
            for a, v in o.algo_observation.items()
            if a in r.ctx.algos and v != o.observation
        )
        data = f"{r.ctx.profile.data_dir}/{dataset_name('<task>', o.quality)}"
        return [
            "## Setup",
            "",
            f"- d3rlpy {', '.join(versions) or '-'}; preprocessing (both): observation "
            f"`{o.observation}`{f' ({own})' if own else ''}, reward `{o.reward}`, "
            f"time limit `{o.time_limit}`",
            f"- data (both): quality `{o.quality}`, `{data}`",
            f"- settings: {o.steps} gradient steps, batch {o.batch_size}, lr {o.lr:g}, CQL "
            f"{o.cql_actions} sampled actions",
            "- evaluation (both): our evaluator, 500 fixed goals (seed 3407), deterministic "
            "policy, 150 steps; seen = the goals in the data's region (ood: the left half, "
            "quarter: its sector), unseen = the others (where the data leaves some unseen)",
            "",
            "Grad steps/s: ours = steps / the training loop's wall time, which includes its "
            "periodic evaluations (every 1 000 steps on 100 goals); d3rlpy = its `fit` loop only "
            "(one CPU thread each). ours - d3rlpy: difference of the means with its 95% CI.",
            "",
            *md_table(head, rows, left=3),
            "",
            *md_table(
                [
                    "task",
                    "data",
                    "algo",
                    "return ours",
                    "return d3rlpy",
                    "steps ours",
                    "steps d3rlpy",
                    "grad steps/s ours",
                    "grad steps/s d3rlpy",
                ],
                speed,
                left=3,
            ),
            "",
        ]
