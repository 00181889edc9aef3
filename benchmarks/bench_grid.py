"""Projected wall time of the default ``make reproduce-tables`` grid from measured rates.

Every job of the grid runs on one thread (``threads=1``), ``n_jobs`` at a time (one per core).
This script measures, on one thread, the gradient steps per second of each algorithm config of
the profile (``profile.algos``, composed through Hydra exactly as the grid's runs, a default
batch of random data; the replay-buffer sampling adds a few per cent, ``bench_train.py``)
and one evaluation on 100 goals. A run then costs ``steps / rate`` plus its periodic and final
evaluations, and the grid's runs are scheduled longest first on ``n_jobs`` workers (the
reproduce app's order). It prints a table per algorithm config and the projected wall time
as configured (with the profile's ``stack_seeds``: each stackable algorithm's seeds in one
job per task, its rate measured stacked, per seed), and the same with the levers a user can
set on this machine: ``algo.precision=fp32`` for CQL's sampled-action term when this CPU
emulates bf16, and ``profile.stack_seeds`` flipped.

    .venv/bin/python benchmarks/bench_grid.py [--steps 100] [--cql-steps 5] [--n-jobs 2]
"""

from __future__ import annotations

import argparse
import heapq
import os
import sys
import time
import warnings
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_losses import ACT, OBS, _batch, _rate, _update  # noqa: E402
from bench_stacked_training import members, step_fn  # noqa: E402

from disa_iql.algorithms import make_algorithm  # noqa: E402
from disa_iql.evaluate import evaluate_policy  # noqa: E402
from disa_iql.networks import make_actor  # noqa: E402
from disa_iql.reproduce.config import register_reproduce_configs  # noqa: E402
from disa_iql.runinfo import machine, native_cpu_bf16  # noqa: E402
from disa_iql.study.launch import stackable  # noqa: E402
from disa_iql.study.registry import load_builtin  # noqa: E402
from disa_iql.train.app import CONFIG_DIR  # noqa: E402


def _algo_config(algo: str, experiment: str, *overrides: str) -> tuple[dict, dict]:
    """The resolved ``algo`` and ``experiment`` nodes of a grid run of ``algo``."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", [f"algo={algo}", f"experiment={experiment}", *overrides])
    node = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
    return node["algo"], node["experiment"]


def _steps_per_s(algo_cfg: dict, steps: int, stacked_seeds: int = 0) -> float:
    """Gradient steps/s of one run (``stacked_seeds``: of a job of that many seeds stacked,
    each of which advances one step per stacked update)."""
    if stacked_seeds:
        step = step_fn(members(algo_cfg, stacked_seeds), stacked=True)
    else:
        step = _update(make_algorithm(algo_cfg, OBS, ACT), _batch())
    _rate(step, 2)  # warm-up
    return _rate(step, steps)


def _eval_s(goals: int, max_steps: int) -> float:
    """One evaluation of an untrained 2 x 256 actor on ``goals`` goals (every episode runs
    the full ``max_steps``: the worst case)."""
    actor = make_actor(OBS, ACT)
    start = time.perf_counter()
    evaluate_policy(actor, "paper", goals, max_steps=max_steps, device=torch.device("cpu"))
    return time.perf_counter() - start


def schedule(durations: list[float], n_jobs: int) -> float:
    """Wall time of ``durations`` run longest first on ``n_jobs`` workers (greedy)."""
    workers = [0.0] * n_jobs
    for d in sorted(durations, reverse=True):
        heapq.heappush(workers, heapq.heappop(workers) + d)
    return max(workers)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="timed steps per algorithm")
    parser.add_argument("--cql-steps", type=int, default=5, help="timed steps for CQL")
    parser.add_argument("--n-jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    register_reproduce_configs()
    load_builtin()  # the study group's configs (reproduce.yaml's default study)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        profile = compose("reproduce").profile
    runs_per_algo = len(profile.tasks) * len(profile.seeds)
    cql = ("algo.precision=fp32",) if not native_cpu_bf16() else ()
    # lever -> (CQL overrides, seeds stacked into one job per algo x task where stackable)
    stack_seeds = bool(profile.get("stack_seeds"))
    levers = {"": ((), stack_seeds)}
    if cql:
        levers["CQL algo.precision=fp32"] = (cql, stack_seeds)
    levers[f"profile.stack_seeds={str(not stack_seeds).lower()}"] = ((), not stack_seeds)
    seeds = len(profile.seeds)

    exp = _algo_config("bc", profile.experiment)[1]
    evals = exp["steps"] // exp["eval_interval"]
    eval_s = _eval_s(100, exp["eval_max_steps"])
    per_run_eval = evals * eval_s * exp["eval_goals"] / 100 + eval_s * exp["final_eval_goals"] / 100
    print(f"## Projected `make reproduce-tables` grid ({machine()})\n")
    print(
        f"Profile `{profile.name}`: {list(profile.algos)} x tasks {list(profile.tasks)} x "
        f"seeds {list(profile.seeds)}, {exp['steps']} steps each, one thread per job, "
        f"{args.n_jobs} jobs at a time. Evaluation per run: {per_run_eval:.0f} s "
        f"({evals} x {exp['eval_goals']} goals + {exp['final_eval_goals']}, measured "
        f"{eval_s:.1f} s per 100 goals).\n"
    )
    print(
        "| lever | algo config | seeds per job | steps/s of each run (1 thread per job) | "
        "min per run (share of its job) | runs |"
    )
    print("|---|---|---|---|---|---|")
    walls = {}
    for lever, (overrides, stack) in levers.items():
        durations = []
        for name in profile.algos:
            extra = overrides if name.startswith("cql") else ()
            stacked = seeds if stack and seeds > 1 and stackable(name) else 0
            algo_cfg, _ = _algo_config(name, profile.experiment, *extra)
            steps = args.cql_steps if name.startswith("cql") else args.steps
            rate = _steps_per_s(algo_cfg, steps // max(1, stacked), stacked)
            if stacked:  # one job per task steps every seed at `rate`, then evaluates each
                job_s = exp["steps"] / rate + stacked * per_run_eval
                durations += [job_s] * (runs_per_algo // stacked)
                run_s = job_s / stacked  # a run's share
            else:
                run_s = exp["steps"] / rate + per_run_eval
                durations += [run_s] * runs_per_algo
            if lever == "" or extra or (stack != stack_seeds and stackable(name)):
                print(
                    f"| {lever or 'as configured'} | {name} | {stacked or 1} | {rate:.1f} | "
                    f"{run_s / 60:.1f} | {runs_per_algo} |"
                )
        walls[lever] = (schedule(durations, args.n_jobs), sum(durations))
    print("\n| lever | projected wall (min) | core-minutes | ratio to as configured |")
    print("|---|---|---|---|")
    base = walls[""][0]
    for lever, (wall, total) in walls.items():
        print(
            f"| {lever or 'as configured'} | {wall / 60:.0f} | {total / 60:.0f} | "
            f"{base / wall:.2f}x |"
        )
    print(f"\nload average after: {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
