"""Copy (or move) run directories of the earlier per-study layouts into a content-addressed run
store: each to ``<store>/<task>/<run tag>-<key>_seed<k>`` (:mod:`disa_iql.train.runkey`), a
run kept under several names stored once, machine paths under ``--root`` made relative.

    python -m disa_iql.study.migrate OLD_SWEEP_DIR... --to multirun/train [--root DIR] [--move]

External runs (``result.json``) go where their runner looks for them (e.g. ``d3rlpy/...``).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from disa_iql.study.registry import load_builtin
from disa_iql.study.runner import RUNNERS
from disa_iql.train.runkey import REPO_ROOT, run_subdir


def portable(value: Any, root: str) -> Any:
    """``value`` (JSON data) with every string under ``root`` made relative to it."""
    if isinstance(value, dict):
        return {k: portable(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [portable(v, root) for v in value]
    if isinstance(value, str) and value.startswith(root):
        return value[len(root) :].lstrip("/") or "."
    return value


def destination(run_dir: Path, root: str) -> str | None:
    """Where the run in ``run_dir`` belongs in a store (its records' paths under ``root``
    made relative); ``None`` for no run."""
    if (run_dir / "config.json").exists() and (run_dir / "results.json").exists():
        return run_subdir(portable(json.loads((run_dir / "config.json").read_text()), root))
    if (run_dir / "result.json").exists():
        result = portable(json.loads((run_dir / "result.json").read_text()), root)
        for runner in RUNNERS.values():
            if found := getattr(runner, "record_subdir", lambda r: None)(result):
                return f"{found}_seed{result['seed']}"
    return None


def migrate(sources: list[Path], store: Path, root: str, move: bool = False) -> dict[str, str]:
    """Every run under ``sources`` into ``store``; returns ``{old dir: new subdir}``. A run
    whose destination holds another run's different results is an error."""
    done: dict[str, str] = {}
    for source in sources:
        for marker in sorted([*source.rglob("results.json"), *source.rglob("result.json")]):
            run_dir = marker.parent
            if (sub := destination(run_dir, root)) is None:
                continue
            target = store / sub
            if target.exists():
                same = all(
                    (target / f.name).read_bytes() == portable_bytes(f, root)
                    for f in run_dir.iterdir()
                    if f.suffix == ".json"
                )
                if not same:
                    raise SystemExit(f"{run_dir} and {target}: one config, other results")
            else:
                target.mkdir(parents=True)
                for f in run_dir.iterdir():
                    if f.suffix == ".json":
                        (target / f.name).write_bytes(portable_bytes(f, root))
                    elif f.is_dir():
                        shutil.copytree(f, target / f.name)
                    else:
                        shutil.copy2(f, target / f.name)
            done[str(run_dir)] = sub
            if move:
                shutil.rmtree(run_dir)
    return done


def portable_bytes(file: Path, root: str) -> bytes:
    """``file`` (JSON) with :func:`portable` paths, written as the apps write it."""
    return json.dumps(portable(json.loads(file.read_text()), root), indent=2).encode()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sources", type=Path, nargs="+")
    parser.add_argument("--to", type=Path, required=True, help="the run store")
    parser.add_argument("--root", default=str(REPO_ROOT), help="paths under it: relative")
    parser.add_argument("--move", action="store_true", help="delete the old directories")
    args = parser.parse_args()
    load_builtin()
    done = migrate(args.sources, args.to, args.root.rstrip("/"), args.move)
    print(f"{len(done)} run directories -> {len(set(done.values()))} in {args.to}")


if __name__ == "__main__":
    main()
