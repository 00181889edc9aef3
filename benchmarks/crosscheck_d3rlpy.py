"""Cross-check against d3rlpy: its BC, IQL (and CQL) on our datasets, evaluated by our evaluator.

    .venv/bin/python benchmarks/crosscheck_d3rlpy.py [--tasks in_dist,ood] [--seeds 0,1,2]
        [--algos bc,iql] [--cql-seeds 0] [--steps 20000] [--skip-ours | --ours-runs DIR]

1. d3rlpy runs: ``benchmarks/d3rlpy_worker.py`` under ``.venv-crosscheck/bin/python``, one
   subprocess per (task, algo, seed), one thread each, into
   ``<runs-dir>/<task>/<algo>_seed<k>/`` (``policy.pt``, ``result.json``, ``worker.log``).
   Runs whose ``result.json`` and ``metrics.json`` exist are reused (resumable).
2. Each exported policy is evaluated by ``disa_iql.evaluate.evaluate_policy`` (500 fixed goals,
   paper action mode, per half) -> ``metrics.json`` next to it.
3. Our runs of the same settings: the training app's run directories
   ``<sweep dir>/<task>/<algo>_seed<k>/``; missing ones are trained by one
   ``python -m disa_iql.train -m ...`` multirun (``--ours-runs DIR`` reads DIR and launches
   nothing; ``--skip-ours`` leaves them out). Their ``config.json`` must hold the requested
   ``preprocess`` settings, steps, batch size and learning rate.
4. ``<results-dir>/CROSSCHECK.md``, ``<results-dir>/crosscheck/runs.csv`` and
   ``summary.json``: mean success with 95 % percentile-bootstrap CIs over seeds, the seen /
   unseen halves of ood, return, steps and gradient steps per second, ours vs d3rlpy.
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from disa_iql.evaluate import EVAL_GOALS, EVAL_SEED, evaluate_policy
from disa_iql.reproduce.stats import bootstrap_ci, bootstrap_diff
from disa_iql.runinfo import cpu_model, write_json
from envs.action_scaling import unit_to_action

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "benchmarks" / "d3rlpy_worker.py"
SOURCES = ("ours", "d3rlpy")
#: our training app's algo config of each d3rlpy algorithm (CQL: 10 sampled actions)
OURS_ALGO = {"bc": "bc", "iql": "iql", "cql": "cql_fast"}
#: the laptop experiment's schedule; other values are passed as overrides
LAPTOP = {"steps": 20000, "learning_rate": 3e-4, "batch_size": 256}
METRICS = (
    "success_rate",
    "right_success_rate",
    "left_success_rate",
    "average_return",
    "average_steps",
)


class CrosscheckError(RuntimeError):
    """A run that cannot be used (failed, or made with other settings)."""


@dataclass(frozen=True)
class RunKey:
    task: str
    algo: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.algo}_seed{self.seed}"


# ----------------------------------------------------------------------------- d3rlpy runs


class TorchScriptPolicy:
    """A d3rlpy ``save_policy`` TorchScript module (observation -> unit action) as our policy:
    reads ``td["observation"]`` and writes ``td["action"]`` in env units."""

    def __init__(self, path: str | Path, low: Sequence[float], high: Sequence[float]) -> None:
        self.module = torch.jit.load(str(path), map_location="cpu").eval()
        self.low = torch.tensor(low, dtype=torch.float32)
        self.high = torch.tensor(high, dtype=torch.float32)

    @torch.no_grad()
    def __call__(self, td):
        obs = td.get("observation").to(torch.float32)
        unit = self.module(obs)
        td.set("action", unit_to_action(unit, self.low.to(unit), self.high.to(unit)))
        return td


def worker_command(
    python: str | Path, dataset: Path, key: RunKey, out: Path, args: argparse.Namespace
) -> list[str]:
    """The ``d3rlpy_worker.py`` command of one run."""
    return [
        str(python),
        str(WORKER),
        "--dataset",
        str(dataset),
        "--algo",
        key.algo,
        "--seed",
        str(key.seed),
        "--steps",
        str(args.steps),
        "--out",
        str(out),
        "--observation",
        args.observation,
        "--reward",
        args.reward,
        "--time-limit",
        args.time_limit,
        "--lr",
        repr(args.lr),
        "--batch-size",
        str(args.batch_size),
        "--cql-actions",
        str(args.cql_actions),
    ]


def check_d3rlpy_result(
    result: dict[str, Any], key: RunKey, args: argparse.Namespace, path: Path
) -> None:
    """Refuse a ``result.json`` written with other settings than those asked."""
    want = {
        "algo": key.algo,
        "seed": key.seed,
        "steps": args.steps,
        "preprocessing": preprocessing(args),
        "settings.lr": args.lr,
        "settings.batch_size": args.batch_size,
    }
    if key.algo == "cql":
        want["settings.cql_actions"] = args.cql_actions
    got = {
        k: (result["settings"].get(k[9:]) if k.startswith("settings.") else result.get(k))
        for k in want
    }
    diff = {k: (got[k], v) for k, v in want.items() if got[k] != v}
    if diff:
        text = ", ".join(f"{k}: {a!r} (wanted {b!r})" for k, (a, b) in diff.items())
        raise CrosscheckError(
            f"{path} was made with other settings ({text}); delete the run directory or "
            "choose another --runs-dir"
        )


def run_d3rlpy(key: RunKey, args: argparse.Namespace, log=print) -> dict[str, Any]:
    """Train (unless done) and evaluate (unless done) one d3rlpy run; returns its record."""
    out = args.runs_dir / key.task / key.name
    dataset = args.data_dir / key.task
    result_file, metrics_file = out / "result.json", out / "metrics.json"
    if not result_file.exists():
        out.mkdir(parents=True, exist_ok=True)
        cmd = worker_command(args.crosscheck_python, dataset, key, out, args)
        env = os.environ | {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        log(f"{key.task}/{key.name}: training ({shlex.join(cmd)})")
        with open(out / "worker.log", "w") as f:
            proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        if proc.returncode != 0 or not result_file.exists():
            tail = (out / "worker.log").read_text().splitlines()[-15:]
            raise CrosscheckError(
                f"d3rlpy worker failed ({proc.returncode}) for {out}:\n" + "\n".join(tail)
            )
    result = json.loads(result_file.read_text())
    check_d3rlpy_result(result, key, args, result_file)
    if metrics_file.exists():
        evaluation = json.loads(metrics_file.read_text())
    else:
        evaluation = evaluate_d3rlpy(out / "policy.pt", dataset, args.eval_goals)
        write_json(metrics_file, evaluation)
        success = evaluation["metrics"]["success_rate"]
        log(
            f"{key.task}/{key.name}: success {success:.1%} (trained "
            f"{result['fit_seconds']:.0f} s, evaluated {evaluation['eval_seconds']:.0f} s)"
        )
    return record("d3rlpy", key, evaluation["metrics"], result["steps"], result["fit_seconds"])


def evaluate_d3rlpy(policy_file: Path, dataset: Path, n_goals: int) -> dict[str, Any]:
    """Our evaluation of an exported d3rlpy policy: metrics and the evaluation's settings."""
    metadata = json.loads((dataset / "metadata.json").read_text())
    norm = metadata["normalization"]
    action_mode = metadata.get("env", {}).get("action_mode", "paper")
    policy = TorchScriptPolicy(policy_file, norm["action_low"], norm["action_high"])
    start = time.perf_counter()
    result = evaluate_policy(policy, action_mode=action_mode, n_goals=n_goals, per_half=True)
    return {
        "metrics": result.metrics,
        "eval_seconds": time.perf_counter() - start,
        "n_goals": n_goals,
        "eval_seed": EVAL_SEED,
        "action_mode": action_mode,
        "policy": str(policy_file),
    }


# ----------------------------------------------------------------------------- our runs


def preprocessing(args: argparse.Namespace) -> dict[str, str]:
    return {"observation": args.observation, "reward": args.reward, "time_limit": args.time_limit}


def ours_commands(args: argparse.Namespace, sweep_dir: Path, keys: list[RunKey]) -> list[list[str]]:
    """The multirun command(s) of the training app that produce our runs ``keys``.

    BC and IQL: one multirun over algos x tasks x seeds; CQL (``cql_fast``) a second one with
    its own seeds. Runs that exist are reused by the app (finished) or resumed (killed).
    """
    pre = preprocessing(args)
    common = [
        "experiment=laptop",
        f"data_dir={args.data_dir.resolve()}",
        "logger=csv",
        f"hydra.sweep.dir={sweep_dir.resolve()}",
        "hydra/launcher=parallel",
        "hydra.launcher.n_jobs=1",
        *(f"preprocess.{k}={v}" for k, v in pre.items()),
    ]
    for name, value in (
        ("steps", args.steps),
        ("learning_rate", args.lr),
        ("batch_size", args.batch_size),
    ):
        if value != LAPTOP[name]:
            common.append(f"experiment.{name}={value}")

    def sweep(values) -> str:
        return ",".join(str(v) for v in dict.fromkeys(values))

    commands = []
    groups = [[k for k in keys if k.algo != "cql"], [k for k in keys if k.algo == "cql"]]
    for group in groups:
        if not group:
            continue
        extra = []
        if group[0].algo == "cql" and args.cql_actions != 10:
            extra.append(f"algo.num_random={args.cql_actions}")
        commands.append(
            [
                sys.executable,
                "-m",
                "disa_iql.train",
                "-m",
                f"algo={sweep(OURS_ALGO[k.algo] for k in group)}",
                f"task={sweep(k.task for k in group)}",
                f"seed={sweep(k.seed for k in group)}",
                *common,
                *extra,
            ]
        )
    return commands


def check_ours_config(config: dict[str, Any], args: argparse.Namespace, path: Path) -> None:
    """Refuse one of our runs made with other preprocessing or schedule than asked."""
    problems = []
    got = config.get("preprocess")
    if got is None:
        problems.append("no 'preprocess' section (made before the preprocess options existed)")
    else:
        got = {k: got.get(k) for k in ("observation", "reward", "time_limit")}
        if got != preprocessing(args):
            problems.append(f"preprocess {got} (wanted {preprocessing(args)})")
    exp = config.get("experiment", {})
    if exp.get("steps") != args.steps:
        problems.append(f"experiment.steps {exp.get('steps')} (wanted {args.steps})")
    if exp.get("batch_size") != args.batch_size:
        problems.append(f"experiment.batch_size {exp.get('batch_size')} (wanted {args.batch_size})")
    lr = config.get("algo", {}).get("lr_actor")
    if lr is None or not np.isclose(lr, args.lr, rtol=1e-9, atol=0.0):
        problems.append(f"algo.lr_actor {lr} (wanted {args.lr})")
    if problems:
        raise CrosscheckError(
            f"{path} was made with other settings: {'; '.join(problems)}. Delete it, train "
            "our runs into another sweep dir (--ours-sweep-dir) or change the settings asked"
        )


def read_ours(sweep_dir: Path, key: RunKey, args: argparse.Namespace) -> dict[str, Any] | None:
    """Our finished run of ``key`` as a record, ``None`` if it has no ``results.json``."""
    run_dir = sweep_dir / key.task / key.name
    if not (run_dir / "results.json").exists():
        return None
    results = json.loads((run_dir / "results.json").read_text())
    config = json.loads((run_dir / "config.json").read_text())
    check_ours_config(config, args, run_dir / "config.json")
    if config.get("algo", {}).get("name") != key.algo:
        raise CrosscheckError(f"{run_dir}: algo {config.get('algo', {}).get('name')!r}")
    trained = results["steps"] - results.get("resumed_from", 0)
    return record(
        "ours", key, results["metrics"], trained, results["timing"]["train_s_this_launch"]
    )


def collect_ours(args: argparse.Namespace, keys: list[RunKey], log=print) -> list[dict]:
    """Our records of ``keys``: read from the sweep dir, training the missing ones first."""
    sweep_dir = args.ours_runs or args.ours_sweep_dir
    missing = [k for k in keys if read_ours(sweep_dir, k, args) is None]
    if missing and args.ours_runs is None:
        for cmd in ours_commands(args, sweep_dir, missing):
            log(f"training our runs: {shlex.join(cmd)}")
            proc = subprocess.run(cmd, cwd=ROOT)
            if proc.returncode != 0:
                log(f"our training multirun exited with {proc.returncode}")
    records, absent = [], []
    for k in keys:
        rec = read_ours(sweep_dir, k, args)
        (records if rec else absent).append(rec or k)
    if absent:
        names = ", ".join(f"{k.task}/{k.name}" for k in absent)
        raise CrosscheckError(f"our runs missing in {sweep_dir}: {names}")
    return records


# ----------------------------------------------------------------------------- tables


def record(
    source: str, key: RunKey, metrics: dict[str, float], steps: int, train_s: float
) -> dict[str, Any]:
    """One row of ``runs.csv``."""
    row: dict[str, Any] = {"source": source, "task": key.task, "algo": key.algo, "seed": key.seed}
    for m in METRICS:
        row[m] = metrics.get(m)
    row["train_steps"] = steps
    row["train_seconds"] = train_s
    row["steps_per_second"] = steps / train_s if train_s > 0 else None
    return row


def summarize(records: list[dict[str, Any]], samples: int = 10_000) -> list[dict[str, Any]]:
    """One entry per (task, algo) in first-seen order: per source, each metric's mean with a
    95 % bootstrap CI and the seeds; ours - d3rlpy success with its bootstrap CI
    (``difference``, and ``unseen_difference`` on ``ood``); the :func:`verdict`."""
    cells = list(dict.fromkeys((r["task"], r["algo"]) for r in records))
    out = []
    for task, algo in cells:
        entry: dict[str, Any] = {"task": task, "algo": algo}
        values: dict[tuple[str, str], list[float]] = {}  # (source, metric) -> per-seed values
        for source in SOURCES:
            cell = (task, algo, source)
            rows = [r for r in records if (r["task"], r["algo"], r["source"]) == cell]
            if not rows:
                entry[source] = None
                continue
            stats: dict[str, Any] = {"seeds": sorted(r["seed"] for r in rows)}
            for m in (*METRICS, "steps_per_second"):
                found = values[source, m] = [r[m] for r in rows if r.get(m) is not None]
                if not found:
                    stats[m] = None
                    continue
                est = bootstrap_ci(np.array(found, dtype=float), samples=samples)
                stats[m] = {"mean": est.mean, "low": est.low, "high": est.high, "n": est.n}
            entry[source] = stats
        for key, metric in (("difference", "success_rate"),
                            ("unseen_difference", "right_success_rate")):  # fmt: skip
            ours, theirs = (values.get((source, metric)) for source in SOURCES)
            entry[key] = None
            if ours and theirs:
                est = bootstrap_diff(np.array(ours), np.array(theirs), samples=samples)
                entry[key] = {"mean": est.mean, "low": est.low, "high": est.high}
        entry["ours_ge_d3rlpy"] = verdict(entry)
        out.append(entry)
    return out


def verdict(entry: dict[str, Any]) -> str:
    """``yes``: our mean success >= d3rlpy's; ``tie``: below, but the 95 % CI of the
    difference includes 0; ``no``: below with a CI excluding 0; ``n/a``: a side is missing."""
    diff = entry.get("difference")
    if diff is None:
        return "n/a"
    return "yes" if diff["mean"] >= 0 else "tie" if diff["high"] >= 0 else "no"


def fmt_diff(stat: dict[str, float] | None) -> str:
    """``-0.4 [-1.2, +0.6]`` (points) or ``-``."""
    if not stat:
        return "-"
    return f"{100 * stat['mean']:+.1f} [{100 * stat['low']:+.1f}, {100 * stat['high']:+.1f}]"


def fmt_rate(stat: dict[str, float] | None, ci: bool = True) -> str:
    """``97.4% [96.0, 98.2]`` (percent) or ``-``."""
    if not stat:
        return "-"
    text = f"{100 * stat['mean']:.1f}%"
    return f"{text} [{100 * stat['low']:.1f}, {100 * stat['high']:.1f}]" if ci else text


def fmt_num(stat: dict[str, float] | None, digits: int = 1) -> str:
    return "-" if not stat else f"{stat['mean']:.{digits}f}"


def _get(entry: dict[str, Any], source: str, metric: str) -> dict[str, float] | None:
    stats = entry.get(source)
    return None if not stats else stats.get(metric)


def _seeds(entry: dict[str, Any], source: str) -> str:
    stats = entry.get(source)
    return "-" if not stats else str(len(stats["seeds"]))


def markdown_tables(summary: list[dict[str, Any]]) -> str:
    """The success table (with the verdict) and the return / length / speed table."""
    head = (
        "| task | algo | seeds ours / d3rlpy | success ours [95% CI] | success d3rlpy [95% CI]"
        " | unseen (right) ours | unseen (right) d3rlpy | seen (left) ours"
        " | seen (left) d3rlpy | ours - d3rlpy (points) [95% CI] | unseen: ours - d3rlpy"
        " | ours >= d3rlpy (mean) |"
    )
    lines = [head, "|" + "---|" * 12]
    for e in summary:
        halves = e["task"] == "ood"
        cols = [
            e["task"],
            e["algo"],
            f"{_seeds(e, 'ours')} / {_seeds(e, 'd3rlpy')}",
            fmt_rate(_get(e, "ours", "success_rate")),
            fmt_rate(_get(e, "d3rlpy", "success_rate")),
        ]
        for m in ("right_success_rate", "left_success_rate"):
            for source in SOURCES:
                cols.append(fmt_rate(_get(e, source, m)) if halves else "-")
        cols += [fmt_diff(e.get("difference")), fmt_diff(e.get("unseen_difference"))]
        cols.append(e["ours_ge_d3rlpy"])
        lines.append("| " + " | ".join(cols) + " |")
    lines += [
        "",
        "| task | algo | return ours | return d3rlpy | steps ours | steps d3rlpy"
        " | grad steps/s ours | grad steps/s d3rlpy |",
        "|" + "---|" * 8,
    ]
    for e in summary:
        cols = [e["task"], e["algo"]]
        for m, digits in (("average_return", 2), ("average_steps", 1), ("steps_per_second", 1)):
            cols += [fmt_num(_get(e, s, m), digits) for s in SOURCES]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def write_runs_csv(path: Path, records: list[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = [
        "source",
        "task",
        "algo",
        "seed",
        *METRICS,
        "train_steps",
        "train_seconds",
        "steps_per_second",
    ]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in records:
            writer.writerow({k: r.get(k) for k in fields})
    return path


# ----------------------------------------------------------------------------- report


def git_version() -> str:
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def environment(
    args: argparse.Namespace, command: str, wall_s: float, d3rlpy_version: str | None
) -> dict[str, Any]:
    return {
        "command": command,
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "code_version": git_version(),
        "platform": platform.platform(),
        "cpu": f"{cpu_model()} ({os.cpu_count()} logical cores)",
        "torch": torch.__version__,
        "d3rlpy": d3rlpy_version,
        "preprocessing": preprocessing(args),
        "settings": {
            "steps": args.steps,
            "lr": args.lr,
            "batch_size": args.batch_size,
            "cql_actions": args.cql_actions,
            "tasks": args.tasks,
            "algos": args.algos,
            "seeds": args.seeds,
            "cql_seeds": args.cql_seeds,
            "eval_goals": args.eval_goals,
            "eval_seed": EVAL_SEED,
            "ours": "skipped" if args.skip_ours else str(args.ours_runs or args.ours_sweep_dir),
        },
        "wall_seconds": wall_s,
    }


def markdown_report(env: dict[str, Any], summary: list[dict[str, Any]]) -> str:
    s, p = env["settings"], env["preprocessing"]
    lines = [
        "# Cross-check: ours vs d3rlpy",
        "",
        "Generated by `benchmarks/crosscheck_d3rlpy.py`; do not edit by hand.",
        "",
        f"- command: `{env['command']}`",
        f"- date: {env['date']}; code version: `{env['code_version']}`",
        f"- machine: {env['platform']}; {env['cpu']}; torch {env['torch']}; "
        f"d3rlpy {env['d3rlpy'] or '-'}",
        f"- preprocessing (both): observation `{p['observation']}`, reward `{p['reward']}`, "
        f"time limit `{p['time_limit']}`",
        f"- settings: {s['steps']} gradient steps, batch {s['batch_size']}, lr {s['lr']:g}, "
        f"CQL {s['cql_actions']} sampled actions; seeds {s['seeds']} (CQL {s['cql_seeds'] or '-'})",
        f"- evaluation (both): our evaluator, {s['eval_goals']} fixed goals (seed "
        f"{s['eval_seed']}), deterministic policy, 150 steps; ood halves: right = unseen, "
        "left = seen",
        f"- our runs: {s['ours']}",
        f"- wall time of this invocation: {env['wall_seconds'] / 60:.1f} min",
        "",
        "Success rate: mean over seeds with a 95 % percentile-bootstrap CI (3 seeds give a "
        "coarse interval, one seed none). Grad steps/s: ours = steps / the training loop's "
        "wall time, which includes its periodic evaluations (every 1 000 steps on 100 goals); "
        "d3rlpy = its `fit` loop only (one CPU thread each). ours - d3rlpy: difference of the "
        "means with a 95 % bootstrap CI (seeds of each side resampled independently); verdict "
        "`yes` when our mean is at least d3rlpy's, `tie` when it is below but the CI includes "
        "0, `no` when the CI excludes 0.",
        "",
        markdown_tables(summary),
        "",
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- main


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x.strip()]


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", type=_names, default=["in_dist", "ood"])
    parser.add_argument("--algos", type=_names, default=["bc", "iql"], help="bc,iql")
    parser.add_argument("--seeds", type=_ints, default=[0, 1, 2])
    parser.add_argument("--cql-seeds", type=_ints, default=[], help="CQL seeds (default none)")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--cql-actions", type=int, default=10)
    parser.add_argument("--observation", choices=["raw", "standardize"], default="raw")
    parser.add_argument("--reward", choices=["minmax", "scale", "authors", "raw"], default="scale")
    parser.add_argument("--time-limit", choices=["truncation", "terminal"], default="truncation")
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data" / "default")
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs" / "crosscheck" / "d3rlpy")
    parser.add_argument("--results-dir", type=Path, default=ROOT / "results")
    parser.add_argument(
        "--ours-sweep-dir",
        type=Path,
        default=ROOT / "multirun" / "train" / "laptop",
        help="where our runs are trained when missing",
    )
    parser.add_argument(
        "--ours-runs",
        type=Path,
        default=None,
        help="read our runs from this sweep dir; launch nothing",
    )
    parser.add_argument("--skip-ours", action="store_true", help="d3rlpy runs only")
    parser.add_argument(
        "--crosscheck-python", type=Path, default=ROOT / ".venv-crosscheck" / "bin" / "python"
    )
    parser.add_argument("--eval-goals", type=int, default=EVAL_GOALS)
    args = parser.parse_args(argv)
    bad = [a for a in [*args.algos] if a not in ("bc", "iql", "cql")]
    if bad:
        parser.error(f"unknown algos {bad}; valid: bc, iql (cql via --cql-seeds)")
    if args.skip_ours and args.ours_runs:
        parser.error("--skip-ours and --ours-runs exclude each other")
    for name in ("data_dir", "runs_dir", "results_dir", "ours_sweep_dir", "ours_runs"):
        value = getattr(args, name)
        if value is not None:
            setattr(args, name, value.resolve())
    return args


def run_keys(args: argparse.Namespace) -> list[RunKey]:
    """Every run in training order: per task the algos x seeds, CQL (its seeds) last."""
    keys = [
        RunKey(t, a, s) for t in args.tasks for a in args.algos if a != "cql" for s in args.seeds
    ]
    keys += [RunKey(t, "cql", s) for t in args.tasks for s in args.cql_seeds]
    return keys


def main(argv: Sequence[str] | None = None) -> list[dict[str, Any]]:
    start = time.perf_counter()
    args = parse_args(argv)
    python = (
        os.path.relpath(sys.executable, ROOT)
        if Path(sys.executable).is_relative_to(ROOT)
        else sys.executable
    )
    command = shlex.join(
        [
            python,
            *(sys.argv if argv is None else [str(WORKER.parent / "crosscheck_d3rlpy.py"), *argv]),
        ]
    )
    torch.set_num_threads(1)
    if not args.crosscheck_python.exists():
        raise SystemExit(
            f"{args.crosscheck_python} not found: create it with `python3 -m venv "
            ".venv-crosscheck && .venv-crosscheck/bin/pip install torch==2.13.0 d3rlpy==2.8.1`"
        )
    keys = run_keys(args)
    records: list[dict[str, Any]] = []
    with tqdm(keys, desc="d3rlpy runs", unit="run", dynamic_ncols=True) as bar:
        for key in bar:
            bar.set_postfix_str(f"{key.task}/{key.name}")
            records.append(run_d3rlpy(key, args, log=tqdm.write))
    if not args.skip_ours:
        records = collect_ours(args, keys, log=print) + records
    versions = {
        json.loads((args.runs_dir / k.task / k.name / "result.json").read_text())["d3rlpy_version"]
        for k in keys
    }
    summary = summarize(records)
    env = environment(
        args, command, time.perf_counter() - start, ", ".join(sorted(versions)) or None
    )
    out = args.results_dir / "crosscheck"
    write_runs_csv(out / "runs.csv", records)
    write_json(out / "summary.json", {"environment": env, "cells": summary})
    report = args.results_dir / "CROSSCHECK.md"
    report.write_text(markdown_report(env, summary))
    print()
    print(markdown_tables(summary))
    print(
        f"\nwrote {report}, {out / 'runs.csv'}, {out / 'summary.json'} "
        f"({env['wall_seconds'] / 60:.1f} min)"
    )
    return summary


if __name__ == "__main__":
    try:
        main()
    except CrosscheckError as error:
        raise SystemExit(f"crosscheck: {error}") from None
