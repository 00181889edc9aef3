"""Steps 1 and 2 of a reproduction: the profile's datasets and one training multirun.

Both run as child processes of the ordinary CLIs (``python -m disa_iql.data generate`` and
``python -m disa_iql.train -m ...``), whose command lines are printed, so any step can be rerun
or launched elsewhere (e.g. with ``hydra/launcher=slurm``) by hand.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path

from disa_iql.reproduce.config import ProfileConfig

REPO_ROOT = Path(__file__).resolve().parents[2]
SHIPPED_CHECKPOINT = REPO_ROOT / "checkpoints" / "behavior"


class ReproduceError(RuntimeError):
    """A step that cannot go on; the message names the problem and the fix."""


def run_command(command: list[str]) -> None:
    """Run ``command`` (output streamed); a non-zero exit is a ``ReproduceError``."""
    print("+ " + shlex.join(command), flush=True)
    code = subprocess.call(command)
    if code != 0:
        raise ReproduceError(f"`{shlex.join(command)}` exited with status {code}")


def dataset_command(name: str, episodes: int, data_dir: Path, checkpoint: Path) -> list[str]:
    """The dataset CLI call writing ``data_dir/name`` with ``episodes`` behaviour episodes."""
    return [
        sys.executable, "-m", "disa_iql.data", "generate", f"dataset={name}",
        f"dataset.n_episodes={episodes}", f"out_dir={data_dir}",
        "behavior_source=checkpoint", f"behavior.checkpoint={checkpoint}",
        f"hydra.run.dir={data_dir}/.logs/{name}",
    ]  # fmt: skip


def existing_dataset(path: Path, episodes: int) -> bool:
    """Whether a finished dataset of ``episodes`` episodes is at ``path``; raises on a foreign
    one (other size or unfinished), which is never overwritten."""
    metadata_file = path / "metadata.json"
    if not path.exists():
        return False
    metadata = json.loads(metadata_file.read_text()) if metadata_file.exists() else {}
    if not metadata.get("complete"):
        raise ReproduceError(
            f"{path} exists but holds no finished dataset (no complete metadata.json); "
            "delete it to have it generated again"
        )
    if metadata["n_episodes"] != episodes:
        raise ReproduceError(
            f"{path} holds {metadata['n_episodes']} episodes but the profile asks for {episodes}; "
            "point profile.data_dir at another directory, set profile.episodes="
            f"{metadata['n_episodes']} to use it, or delete it"
        )
    return True


def ensure_datasets(profile: ProfileConfig, checkpoint: Path, tasks: list[str]) -> None:
    """Generate the datasets of ``tasks`` that ``profile.data_dir`` lacks; reuse the others."""
    data_dir = Path(profile.data_dir).resolve()
    for name in tasks:
        path = data_dir / name
        if existing_dataset(path, profile.episodes):
            print(f"dataset {path}: present ({profile.episodes} episodes), reused")
            continue
        if not (checkpoint / "policy.pt").exists():
            raise ReproduceError(
                f"no behaviour checkpoint at {checkpoint} to build {path} from; "
                "set behavior_checkpoint=<dir> or train one with `make behavior`"
            )
        run_command(dataset_command(name, profile.episodes, data_dir, checkpoint))


def sweep_dir(runs_dir: str | Path, profile: ProfileConfig) -> Path:
    """Where the grid's runs live: ``<runs_dir>/<experiment>/<task>/<run name>_seed<seed>``."""
    return Path(runs_dir).resolve() / profile.experiment


def training_command(
    profile: ProfileConfig, runs_dir: str | Path, n_jobs: int, *, tasks: list[str],
    algos: list[str], penalties: list[str], seeds: list[int],
) -> list[str]:  # fmt: skip
    """One ``python -m disa_iql.train -m`` call over tasks x algos x penalties x seeds.

    The first swept key varies slowest: ``algos`` first, so its first entries (the longest
    jobs in the profiles) start first.
    """

    def sweep(values: list) -> str:
        return ",".join(str(v) for v in values)

    return [
        sys.executable, "-m", "disa_iql.train", "-m",
        f"algo={sweep(algos)}", f"penalty={sweep(penalties)}", f"task={sweep(tasks)}",
        f"seed={sweep(seeds)}", f"experiment={profile.experiment}",
        f"data_dir={Path(profile.data_dir).resolve()}", f"logger={profile.logger}",
        f"hydra.sweep.dir={sweep_dir(runs_dir, profile)}", f"hydra.launcher.n_jobs={n_jobs}",
        *profile.train_overrides,
    ]  # fmt: skip
