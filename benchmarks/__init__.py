"""The benchmark scripts (run as ``python benchmarks/x.py``); a package only so that
import-linter places them above the library (``[tool.importlinter]`` in pyproject.toml)."""
