"""``make demo``: roll out the scripted controller on a few goals and save a trajectory plot."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from envs.controllers import ScriptedController
from envs.factory import make_env
from envs.goals import GOAL_REGIONS, sample_goals
from envs.render import save_rollouts_png
from envs.rollout import run_episodes


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n-goals", type=int, default=8, help="episodes, one goal each")
    parser.add_argument("--seed", type=int, default=3407)
    parser.add_argument("--goal-region", default="full", choices=sorted(GOAL_REGIONS))
    parser.add_argument("--out", type=Path, default=Path("outputs/scripted"))
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    env = make_env({"goal_region": args.goal_region}, args.n_goals, seed=args.seed)
    goals = sample_goals(
        args.n_goals, args.goal_region, generator=torch.Generator().manual_seed(args.seed)
    )
    start = time.perf_counter()
    ep = run_episodes(env, ScriptedController(env), goals)
    elapsed = time.perf_counter() - start

    args.out.mkdir(parents=True, exist_ok=True)
    png = save_rollouts_png(
        args.out / "trajectories.png",
        [c[: int(s) + 1].numpy() for c, s in zip(ep.com, ep.steps, strict=True)],
        ep.goals.numpy(),
        bodies=ep.body.numpy(),
        successes=ep.success.tolist(),
        title=f"scripted controller, {args.n_goals} goals ({args.goal_region})",
    )
    summary = {
        "n_goals": args.n_goals,
        "seed": args.seed,
        "goal_region": args.goal_region,
        "success_rate": ep.success.float().mean().item(),
        "average_return": ep.returns.mean().item(),
        "average_steps": ep.steps.float().mean().item(),
        "mean_final_distance_m": ep.final_distance.mean().item(),
        "wall_time_s": elapsed,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"scripted controller on {args.n_goals} goals ({args.goal_region}, seed {args.seed})")
    for key in ("success_rate", "average_return", "average_steps", "mean_final_distance_m"):
        print(f"  {key:<24}{summary[key]:10.3f}")
    print(f"  figure  {png}\n  summary {args.out / 'summary.json'}")


if __name__ == "__main__":
    main()
