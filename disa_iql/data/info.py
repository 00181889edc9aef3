"""Dataset summaries: episode statistics, a readable report and a goal-coverage PNG.

``python -m disa_iql.data info PATH [--png FILE]`` validates the dataset at PATH, prints its
summary and draws every episode's goal in the plane (green: reached, red: missed).
``python -m disa_iql.data info PATH PATH ... [--out FILE]`` validates several datasets (e.g.
the qualities of one region: data/ood data/ood-medium ...), draws each one's goals, prints a
table comparing them and draws their episode returns, a histogram per dataset (default
``<first>_returns.png`` beside the first dataset).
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
    ]
    quality = metadata.get("quality")
    if quality:
        parts = ", ".join(f"{p['name']} {p['n_episodes']}" for p in quality["parts"])
        lines.append(f"  quality         {quality['name']} (episodes: {parts})")
    lines += [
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


def quality_name(metadata: dict) -> str:
    """The dataset's quality (``metadata["quality"]["name"]``); ``-`` for datasets written
    before qualities existed or imported from elsewhere."""
    return (metadata.get("quality") or {}).get("name", "-")


#: columns of :func:`format_comparison`: header, summary key (or a function), format
COLUMNS = (
    ("name", lambda m: m["name"], "{}"),
    ("quality", quality_name, "{}"),
    ("episodes", "n_episodes", "{}"),
    ("transitions", "n_transitions", "{}"),
    ("success", "success_rate", "{:.3f}"),
    ("return mean", "return_mean", "{:.2f}"),
    ("std", "return_std", "{:.2f}"),
    ("min", "return_min", "{:.2f}"),
    ("max", "return_max", "{:.2f}"),
)


def format_comparison(metadatas: list[dict]) -> str:
    """A table of the datasets' ``metadata`` (``summary`` recomputed or as stored), one row
    each: name, quality, episodes, transitions, success rate, return mean / std / min / max."""
    rows = [
        [fmt.format(key(m) if callable(key) else m["summary"][key]) for _, key, fmt in COLUMNS]
        for m in metadatas
    ]
    header = [name for name, _, _ in COLUMNS]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(COLUMNS))]

    def line(cells: list[str]) -> str:
        # name and quality left-aligned, the numbers right-aligned
        pairs = enumerate(zip(cells, widths, strict=True))
        text = [c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in pairs]
        return "  ".join(text).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


def plot_returns(
    returns: dict[str, torch.Tensor], png: str | Path, title: str = "episode returns"
) -> Path:
    """One histogram per dataset of its episode returns (raw reward sums; ``returns``: name
    -> float [episodes]), stacked on one shared return axis."""
    from matplotlib.figure import Figure

    values = [r.double() for r in returns.values()]
    lo = min(float(v.min()) for v in values)
    hi = max(float(v.max()) for v in values)
    edges = torch.linspace(lo, hi if hi > lo else lo + 1.0, 41).tolist()
    fig = Figure(figsize=(7, 1.8 * len(values) + 0.8))
    axes = fig.subplots(len(values), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (name, v) in zip(axes, returns.items(), strict=True):
        ax.hist(v.numpy(), bins=edges, color="tab:blue", alpha=0.8)
        ax.axvline(float(v.mean()), color="k", lw=0.8, ls="--")
        ax.set_ylabel("episodes")
        ax.set_title(f"{name}: {len(v)} episodes, mean {float(v.mean()):.2f}", fontsize=9)
    axes[-1].set_xlabel("episode return (raw reward sum)")
    fig.suptitle(title)
    png = Path(png)
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=120, bbox_inches="tight")
    return png


def main(argv: list[str] | None = None) -> None:
    """``info PATH... [--png FILE] [--out FILE] [--json] [--no-checksums] [--debug]``; an
    expected error prints one line ``error: ...`` and exits with status 2 (the traceback with
    ``--debug``)."""
    parser = argparse.ArgumentParser(prog="python -m disa_iql.data info", description=__doc__)
    parser.add_argument(
        "path",
        type=Path,
        nargs="+",
        help="dataset directory (e.g. data/in_dist); several: compare them (data/ood data/ood-*)",
    )
    parser.add_argument(
        "--png",
        type=Path,
        help="coverage figure of one dataset (default outputs/data/NAME_goals.png)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="returns figure of several datasets (default FIRST_returns.png beside the first)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--no-checksums", action="store_true", help="skip the SHA-256 pass")
    parser.add_argument("--debug", action="store_true", help="full tracebacks of errors")
    args = parser.parse_args(argv)
    if len(args.path) > 1 and args.png:
        parser.error("--png names the coverage figure of one dataset; with several use --out")
    with reported_errors(debug=args.debug):
        if len(args.path) == 1:
            _info(args)
        else:
            _compare(args)


def _open(path: Path, checksums: bool) -> tuple[dict, TensorDictBase, Path]:
    """A validated dataset's metadata (summary recomputed from its arrays), arrays and the
    coverage figure drawn at ``outputs/data/NAME_goals.png``."""
    from disa_iql.data.storage import open_dataset

    dataset = open_dataset(path, checksums=checksums)
    meta = {**dataset.metadata, "summary": episode_summary(dataset.data)}
    return meta, dataset.data, Path("outputs/data") / f"{path.name}_goals.png"


def _coverage(meta: dict, data: TensorDictBase, png: Path) -> None:
    title = f"{meta['name']}: goals ({meta['env']['goal_region']})"
    with output_errors(f"the coverage figure {png}", "choose another --png"):
        plot_goal_coverage(data, png, title=title)


def _info(args: argparse.Namespace) -> None:
    meta, data, png = _open(args.path[0], checksums=not args.no_checksums)
    png = args.png or png
    _coverage(meta, data, png)
    if args.json:
        print(json.dumps(meta["summary"], indent=2))
    else:
        print(format_summary(meta))
        print(f"  coverage figure {png}")


def _compare(args: argparse.Namespace) -> None:
    metas, returns, pngs = [], {}, []
    for path in args.path:
        meta, data, png = _open(path, checksums=not args.no_checksums)
        _coverage(meta, data, png)
        metas.append(meta)
        returns[f"{meta['name']} ({quality_name(meta)})"] = episode_returns(data)
        pngs.append(png)
    first = args.path[0]
    out = args.out or first.parent / f"{first.absolute().name}_returns.png"
    with output_errors(f"the returns figure {out}", "choose another --out"):
        plot_returns(returns, out, title=f"episode returns: {', '.join(m['name'] for m in metas)}")
    if args.json:
        rows = [{"name": m["name"], "quality": quality_name(m), **m["summary"]} for m in metas]
        print(json.dumps(rows, indent=2))
        return
    print(format_comparison(metas))
    print(f"returns figure   {out}")
    for png in pngs:
        print(f"coverage figure  {png}")
