"""CLI: ``python -m disa_iql.data generate [HYDRA OVERRIDES]`` or ``... info PATH``."""

from __future__ import annotations

import sys

USAGE = """usage:
  python -m disa_iql.data generate [Hydra overrides]   write a dataset (conf/datasets.yaml)
      e.g. dataset=ood behavior_source=scripted dataset.n_episodes=500 out_dir=data
           --multirun dataset=in_dist,ood               both datasets
  python -m disa_iql.data info PATH [--png FILE]         validate and summarise a dataset"""


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    command = argv[0] if argv else None
    if command == "generate":
        from disa_iql.data.app import main as generate

        sys.argv = [f"{sys.argv[0]} generate", *argv[1:]]  # Hydra parses sys.argv
        generate()
    elif command == "info":
        from disa_iql.data.info import main as info

        info(argv[1:])
    else:
        print(USAGE, file=sys.stderr)
        raise SystemExit(0 if command in ("-h", "--help") else 2)


if __name__ == "__main__":
    main()
