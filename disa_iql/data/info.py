"""Dataset summaries: episode statistics, a readable report and a goal-coverage PNG.

``python -m disa_iql.data info PATH [--png FILE]`` validates the dataset at PATH, prints its
summary and draws every episode's goal in the plane (green: reached, red: missed).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
from tensordict import TensorDictBase

from disa_iql.data.normalize import episode_returns
from disa_iql.errors import output_errors, reported_errors
from envs.goals import goal_half


def episode_summary(data: TensorDictBase) -> dict:
    """Episodes, transitions, success rate, episode length and return statistics of ``data``."""
    last = data.get(("next", "done"))[:, 0]
    n_episodes = int(last.sum())
    returns = episode_returns(data)
    length = (data.get("step")[last] + 1).to(torch.float64)
    success = data.get(("next", "success"))[last, 0]
    left = goal_half(data.get("goal")[last])
    return {
        "n_episodes": n_episodes,
        "n_transitions": len(data),
        "success_rate": success.double().mean().item(),
        "success_rate_left_half": success[left].double().mean().item() if left.any() else None,
        "success_rate_right_half": success[~left].double().mean().item() if (~left).any() else None,
        "mean_episode_length": length.mean().item(),
        "max_episode_length": int(length.max()),
        "return_mean": returns.mean().item(),
        "return_std": returns.std().item() if n_episodes > 1 else 0.0,
        "return_min": returns.min().item(),
        "return_max": returns.max().item(),
    }


def format_summary(metadata: dict) -> str:
    """Human-readable report of a dataset's ``metadata.json``."""
    s, env = metadata["summary"], metadata["env"]
    behavior = metadata["behavior"]
    lines = [
        f"dataset {metadata['name']!r}: goals {env['goal_region']!r}, "
        f"action mode {env['action_mode']!r}, max {env['max_steps']} steps",
        f"  behaviour       {behavior.get('kind')} {behavior.get('path') or ''}".rstrip(),
        f"  noise           std {metadata['noise']['std']}, epsilon {metadata['noise']['epsilon']}",
        f"  episodes        {s['n_episodes']}",
        f"  transitions     {s['n_transitions']}",
        f"  success rate    {s['success_rate']:.3f}",
        f"  episode length  mean {s['mean_episode_length']:.1f}, max {s['max_episode_length']}",
        f"  return          mean {s['return_mean']:.2f} (std {s['return_std']:.2f}, "
        f"min {s['return_min']:.2f}, max {s['return_max']:.2f})",
    ]
    for half in ("left", "right"):
        rate = s.get(f"success_rate_{half}_half")
        if rate is not None:
            lines.append(f"  success {half:<6} {rate:.3f}")
    timing = metadata.get("timing")
    if timing:
        lines.append(
            f"  collection      {timing['collect_s']:.1f} s, "
            f"{timing['transitions_per_s']:.0f} transitions/s"
        )
    return "\n".join(lines)


def plot_goal_coverage(data: TensorDictBase, png: str | Path, title: str = "") -> Path:
    """Scatter every episode's goal (m), green if reached, red if missed; annulus outlined."""
    from matplotlib.figure import Figure

    last = data.get(("next", "done"))[:, 0]
    goal = data.get("goal")[last].numpy()
    success = data.get(("next", "success"))[last, 0].numpy()
    fig = Figure(figsize=(6, 6))
    ax = fig.subplots()
    size = max(0.5, min(8.0, 4000 / max(len(goal), 1)))
    for mask, color, label in ((success, "tab:green", "reached"), (~success, "tab:red", "missed")):
        ax.scatter(
            goal[mask, 0],
            goal[mask, 1],
            s=size,
            c=color,
            lw=0,
            alpha=0.6,
            label=f"{label} ({int(mask.sum())})",
        )
    angle = torch.linspace(0, 2 * math.pi, 200)
    for radius in (0.3, 0.8):
        ax.plot(radius * torch.cos(angle), radius * torch.sin(angle), "k--", lw=0.6)
    ax.plot(0, 0, "k+", ms=8)
    ax.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title=title)
    ax.legend(loc="upper right", fontsize=8)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120, bbox_inches="tight")
    return png


def main(argv: list[str] | None = None) -> None:
    """``info PATH [--png FILE] [--json] [--no-checksums] [--debug]``; an expected error prints
    one line ``error: ...`` and exits with status 2 (the traceback with ``--debug``)."""
    parser = argparse.ArgumentParser(prog="python -m disa_iql.data info", description=__doc__)
    parser.add_argument("path", type=Path, help="dataset directory (e.g. data/in_dist)")
    parser.add_argument(
        "--png", type=Path, help="coverage figure (default outputs/data/NAME_goals.png)"
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-checksums", action="store_true", help="skip the SHA-256 pass")
    parser.add_argument("--debug", action="store_true", help="full tracebacks of errors")
    args = parser.parse_args(argv)
    with reported_errors(debug=args.debug):
        _info(args)


def _info(args: argparse.Namespace) -> None:
    from disa_iql.data.storage import open_dataset

    dataset = open_dataset(args.path, checksums=not args.no_checksums)
    meta = {**dataset.metadata, "summary": episode_summary(dataset.data)}
    png = args.png or Path("outputs/data") / f"{args.path.name}_goals.png"
    title = f"{meta['name']}: goals ({meta['env']['goal_region']})"
    with output_errors(f"the coverage figure {png}", "choose another --png"):
        plot_goal_coverage(dataset.data, png, title=title)
    if args.json:
        print(json.dumps(meta["summary"], indent=2))
    else:
        print(format_summary(meta))
        print(f"  coverage figure {png}")
