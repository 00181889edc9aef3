"""CLI: evaluate a training checkpoint on the fixed goals (``disa-evaluate``). Writes
``metrics.json``, ``trajectories.npz`` and ``trajectories.png`` next to the run, or to
``--out``::

    python -m disa_iql.train.evaluate runs/train/ood/disa_iql_count_seed0/checkpoints/latest.pt
    python -m disa_iql.train.evaluate CHECKPOINT --task ood --goals 500 --device cpu
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

from disa_iql.errors import output_errors, reported_errors
from disa_iql.evaluate import EVAL_GOALS, evaluate_policy, save_evaluation
from disa_iql.train.checkpoint import load_policy
from disa_iql.train.config import resolve_device
from envs.goals import RADIUS_RANGE


def _positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def main(argv: Sequence[str] | None = None) -> dict[str, float]:
    """CLI: evaluate a training checkpoint; prints and returns its metrics. Expected errors
    (a missing, unreadable or corrupted checkpoint, no GPU) print one line; ``--debug`` shows
    the traceback."""
    parser = argparse.ArgumentParser(prog="python -m disa_iql.train.evaluate", description=__doc__)
    parser.add_argument("checkpoint", type=Path, help="a run's checkpoints/latest.pt")
    parser.add_argument("--task", choices=["in_dist", "ood"], help="default: the run's task")
    parser.add_argument("--goals", type=_positive_int, default=EVAL_GOALS, help="number of goals")
    parser.add_argument("--max-steps", type=_positive_int, default=150)
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda")
    parser.add_argument("--out", type=Path, help="default: <run dir>/eval_step<step>")
    parser.add_argument("--debug", action="store_true", help="full traceback on errors")
    args = parser.parse_args(argv)
    with reported_errors(args.debug):
        return _evaluate_checkpoint(args)


def _evaluate_checkpoint(args: argparse.Namespace) -> dict[str, float]:
    device = resolve_device(args.device)
    policy, meta, step = load_policy(args.checkpoint, device)
    task = meta.config["task"]
    region = {"in_dist": "full", "ood": "left"}.get(args.task, task["goal_region"])
    start = time.perf_counter()
    result = evaluate_policy(
        policy,
        action_mode=task["action_mode"],
        n_goals=args.goals,
        max_steps=args.max_steps,
        device=device,
        goal_region=task["eval_goal_region"],
        radius_range=tuple(task["eval_radius_range"]),
        per_sector=task["per_sector"],
        seen=(region, tuple(task.get("radius_range", RADIUS_RANGE))),
    )
    seconds = time.perf_counter() - start
    out = args.out or args.checkpoint.resolve().parent.parent / f"eval_step{step}"
    name = meta.config["algo"]["name"]
    with output_errors(
        f"the evaluation to {out}", "nothing was written; free space or choose another --out"
    ):
        save_evaluation(result, out, title=f"{name}, step {step}, {args.task or task['name']}")
    print(f"{args.goals} episodes in {seconds:.1f} s on {device}; written to {out}")
    for key, value in result.metrics.items():
        print(f"  {key:24s} {value:.4f}")
    return result.metrics


if __name__ == "__main__":
    main()
