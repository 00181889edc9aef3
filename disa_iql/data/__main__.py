"""CLI: ``python -m disa_iql.data generate [HYDRA OVERRIDES]``, ``... info PATH...``,
``... export-minari PATH --id ID`` or ``... import-minari ID --out DIR``."""

from __future__ import annotations

import os
import sys

USAGE = """usage:
  python -m disa_iql.data generate [Hydra overrides]   write a dataset (conf/datasets.yaml)
      e.g. dataset=ood behavior_source=scripted dataset.n_episodes=500 out_dir=data
           --multirun dataset=in_dist,ood               both datasets
           dataset=ood quality=medium_replay            D4RL quality: expert (default), medium,
                                                        medium_replay, medium_expert
  python -m disa_iql.data info PATH [--png FILE]         validate and summarise a dataset
  python -m disa_iql.data info PATH PATH... [--out FILE] compare datasets (table, returns figure)
  python -m disa_iql.data export-minari PATH --id ID [--root DIR] [--overwrite]
                                                         write a Minari dataset (.[minari])
  python -m disa_iql.data import-minari ID --out DIR [--root DIR] [--overwrite] [--env-id ID]
                                                         Minari dataset -> our format
An expected error prints one line `error: ...` (exit status 2); --debug shows the traceback."""


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    command = argv[0] if argv else None
    if command == "generate":
        from disa_iql.data.app import main as generate

        overrides = [a for a in argv[1:] if a != "--debug"]
        if len(overrides) < len(argv) - 1:  # Hydra has no --debug: same as HYDRA_FULL_ERROR=1
            os.environ["HYDRA_FULL_ERROR"] = "1"
        sys.argv = [f"{sys.argv[0]} generate", *overrides]  # Hydra parses sys.argv
        generate()
    elif command == "info":
        from disa_iql.data.info import main as info

        info(argv[1:])
    elif command in ("export-minari", "import-minari"):
        from disa_iql.data.minari_io import main as minari_main

        minari_main(command, argv[1:])
    else:
        print(USAGE, file=sys.stderr)
        raise SystemExit(0 if command in ("-h", "--help") else 2)


if __name__ == "__main__":
    main()
