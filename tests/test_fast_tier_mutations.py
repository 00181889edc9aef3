"""The fast tier (`make test`) catches real faults: each mutation below, applied to a scratch
copy of the repository, makes the fast tier fail, and the tests that fail pass on the same
copy without it (so the failure is the mutation's, not the copy's).

Marked `mutation` (each mutated run goes until its first failure, minutes each): run by
`make test-mutations`, not by `make test-all` / CI.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: (id, file, original text, mutated text): each original occurs exactly once in its file
MUTATIONS = [
    (
        "iql_expectile_weight_flipped",
        "disa_iql/losses/iql.py",
        "self.loss_value_diff(min_q - value, self.expectile)",
        "self.loss_value_diff(min_q - value, 1 - self.expectile)",
    ),
    (
        "disa_penalty_dropped_from_actor_advantage",
        "disa_iql/losses/iql.py",
        "            advantage = advantage - shift\n",
        "            advantage = advantage\n",
    ),
    (
        "transverse_friction_1.4",
        "envs/params.py",
        "mu_transverse: float = 1.5",
        "mu_transverse: float = 1.4",
    ),
    (
        "count_penalty_formula_changed",
        "disa_iql/penalties/count.py",
        "return (numerator / n).clamp_max(",
        "return (numerator / n.sqrt()).clamp_max(",
    ),
]

#: the fast tier's files that hold the checks of these parts, collected first so that ``-x``
#: stops early; ``tests`` then adds every other file (pytest collects each file once)
FIRST = ["tests/test_env_parity.py", "tests/test_losses.py", "tests/test_penalties.py"]
FAILED = re.compile(r"^FAILED (\S+?)(?: - |$)", re.MULTILINE)


def scratch_copy(dst: Path) -> Path:
    """The repository's tracked files, as they are in the working tree, copied to ``dst``."""
    files = subprocess.run(
        ["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, files):
        src = REPO / os.fsdecode(name)
        if src.is_file():
            (dst / src.relative_to(REPO)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / src.relative_to(REPO))
    return dst


def fast_tier(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """The fast tier as `make test` runs it (``pyproject.toml``'s options), from ``cwd``: its
    ``disa_iql`` and ``envs`` are the ones imported, by the tests and by the CLIs they start
    (``PYTHONPATH`` comes before the editable install of the repository)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}
    env["PYTHONPATH"] = os.pathsep.join([str(cwd), env.get("PYTHONPATH", "")])  # subprocesses
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )


def mutate(path: Path, original: str, mutated: str) -> None:
    text = path.read_text()
    assert text.count(original) == 1, f"{path}: the mutation's text is not there once"
    path.write_text(text.replace(original, mutated))


@pytest.mark.mutation
@pytest.mark.parametrize(
    ("name", "file", "original", "mutated"), MUTATIONS, ids=[m[0] for m in MUTATIONS]
)
def test_fast_tier_fails_on_mutation(name, file, original, mutated, tmp_path):
    copy = scratch_copy(tmp_path / "repo")
    mutate(copy / file, original, mutated)
    run = fast_tier(copy, "-x", "-n", "2", *FIRST, "tests")
    failed = FAILED.findall(run.stdout)  # -x under xdist exits 2 (interrupted) after them
    assert run.returncode in (1, 2) and failed, f"{name}: not caught\n{run.stdout[-3000:]}"
    (copy / file).write_text((REPO / file).read_text())  # undo: the same tests now pass
    again = fast_tier(copy, *failed)
    assert again.returncode == 0, f"{failed} fail without the mutation\n{again.stdout[-3000:]}"
    print(f"{name}: caught by {failed}")
