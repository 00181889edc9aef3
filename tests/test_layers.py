"""The import layering as a contract: import-linter's contracts (``[tool.importlinter]`` in
pyproject.toml) are kept by the tree, and each of them fails on a scratch copy with one bad
import injected, so a kept contract is evidence, not a checker that cannot fail."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "disa_iql", "benchmarks")
TOP = "top level: benchmarks > disa_iql > envs"
CORE = "disa_iql: reproduce > study > train > the library core's tiers"
CYCLES = "no import cycles between sibling modules, in every package"


def lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` (the venv's, beside this interpreter) on ``cwd``'s pyproject.toml; it
    puts ``cwd`` first on sys.path, so the packages analysed are the ones under ``cwd``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    return subprocess.run(
        [str(Path(sys.executable).parent / "lint-imports"), "--no-cache", "--no-logo"],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_import_layering_is_kept():
    result = lint_imports(ROOT)
    out = result.stdout + result.stderr
    assert result.returncode == 0, out
    for name in (TOP, CORE, CYCLES):
        assert f"{name} KEPT" in out, out
    assert "Contracts: 3 kept, 0 broken." in out, out


# (file, appended code, the contract it breaks, a line of the report naming the import)
INJECTIONS = {
    "envs imports train": (
        "envs/physics.py",
        "import disa_iql.train\n",
        TOP,
        "- envs.physics -> disa_iql.train (l.",
    ),
    "the dataset stack imports the learning stack": (
        "disa_iql/data/__init__.py",
        "import disa_iql.algorithms\n",
        CORE,
        "- disa_iql.data -> disa_iql.algorithms (l.",
    ),
    "a function-level import closes a cycle in train": (
        "disa_iql/train/loop.py",
        "def _late():\n    import disa_iql.train.app\n",
        CYCLES,
        "- .loop -> .app (1 import)",
    ),
}


@pytest.mark.parametrize("case", INJECTIONS)
def test_a_bad_import_breaks_the_contract(case, tmp_path):
    path, code, contract, line = INJECTIONS[case]
    for package in PACKAGES:
        shutil.copytree(
            ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    shutil.copy2(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    with open(tmp_path / path, "a") as f:
        f.write("\n" + code)
    result = lint_imports(tmp_path)
    out = result.stdout + result.stderr
    assert result.returncode != 0, out
    assert f"{contract} BROKEN" in out and line in out, out
