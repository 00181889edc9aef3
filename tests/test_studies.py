"""docs/studies.md's plugin study, written from the doc's own code blocks to a directory
outside the repository, run by the real reproduction app on smoke-size runs; and the engine's
parts without training: the registry, the options, the cells' run directories, a dry run."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from cli_helpers import plugin_loaded, run_module
from hydra import compose, initialize_config_dir
from test_extending import write_plugin

import disa_iql.reproduce.config  # noqa: F401  (the reproduce and profile schemas)
from disa_iql.study import STUDIES, SUCCESS, Arm, Context, Contrast
from disa_iql.study.records import CellRuns, Run
from disa_iql.study.registry import load_builtin
from disa_iql.study.results import Results
from disa_iql.study.runner import CONFIG_DIR, Cell, commands, subdirs
from disa_iql.study.spec import verdict

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "studies.md"
#: one BC run of 20 steps per arm, a few goals
TINY = [
    "algo.hidden_sizes=[32,32]",
    "experiment.steps=20",
    "experiment.batch_size=32",
    "experiment.log_interval=10",
    "experiment.eval_interval=20",
    "experiment.eval_goals=4",
    "experiment.final_eval_goals=8",
    "experiment.eval_max_steps=20",
    "experiment.progress=false",
]


def test_a_plugin_study_runs_from_the_command_line(tmp_path, capfd, monkeypatch):
    """The reproduction app in this process (its training child is a new one, which imports the
    plugin from ``DISA_IQL_PLUGINS`` and ``PYTHONPATH`` as a user's would)."""
    where = tmp_path / "user_code"
    assert set(write_plugin(where, DOC)) == {"my_studies/__init__.py", "my_studies/heads.py"}
    args = [
        "study=heads",
        "study.heads=[deterministic]",
        "profile=smoke",
        "profile.seeds=[0]",
        "profile.tasks=[in_dist]",
        "profile.episodes=16",
        "launcher=basic",
        f"profile.data_dir={tmp_path / 'data'}",
        f"runs_dir={tmp_path / 'runs'}",
        f"profile.results_dir={tmp_path / 'results'}",
        "read_runs=[]",
        "profile.train_overrides=[" + ",".join(f"'{o}'" for o in TINY) + "]",
    ]
    with plugin_loaded(where, "my_studies", monkeypatch):
        result = run_module(
            "disa_iql.reproduce", args, capfd, cwd=tmp_path, env={"WANDB_SILENT": "true"}
        )
    assert result.code == 0, result.output[-4000:]
    out = tmp_path / "results" / "heads"
    report = (out / "REPORT.md").read_text()
    assert report.startswith("# BC: which policy head\n")
    assert "by `python -m disa_iql.reproduce study=heads" in report
    row = next(ln for ln in report.splitlines() if ln.startswith("| deterministic | BC |"))
    assert re.fullmatch(r"\| deterministic \| BC \| \d+\.\d \| - \| \d+ \|", row), row
    (line,) = (out / "runs.jsonl").read_text().splitlines()
    run = json.loads(line)
    assert (run["arm"], run["task"], run["algo"], run["seed"]) == (
        "deterministic",
        "in_dist",
        "bc",
        0,
    )
    run_dir = Path(run["run"]) if Path(run["run"]).is_absolute() else tmp_path / run["run"]
    assert re.fullmatch(r"bc-[0-9a-f]{12}_seed0", run_dir.name) and run_dir.parent.name == "in_dist"
    assert (
        json.loads((run_dir / "config.json").read_text())["algo"]["policy_head"] == "deterministic"
    )
    assert (out / "figures" / "in_dist.png").read_bytes()[:4] == b"\x89PNG"


def _context(**options) -> Context:
    load_builtin()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(
            "reproduce",
            overrides=[
                "profile=default",
                "study=ablation",
                *(f"study.{k}={v}" for k, v in options.items()),
            ],
        )
    return Context(
        cfg.study, cfg.profile, list(cfg.study.tasks), ["iql", "disa_iql"], [0, 1], "runs", ["runs"]
    )


def test_every_built_in_study_is_registered_with_its_options():
    load_builtin()
    assert {
        "tables",
        "ablation",
        "baselines",
        "attribution",
        "shifts",
        "precision",
        "crosscheck",
    } <= set(STUDIES)
    ctx = _context(scales="[0.1]")
    assert ctx.options.scales == [0.1] and ctx.options.penalties[0] == "none"
    assert ctx.profile.studies.ablation.scales == [0.03, 0.1, 0.3, 1, 3]  # the profile's own


def test_one_config_one_run_directory_whatever_the_arm_calls_it():
    """The attribution's IQL under `protocol=authors` and the baseline variant with the
    authors' reward and time limits are one config: one run directory, found by both."""
    ctx = _context()
    authors = Cell(Arm("authors", ("protocol=authors",)), "ood", "iql")
    variant = Cell(
        Arm(
            "reward authors, time limit terminal",
            ("preprocess.reward=authors", "preprocess.time_limit=terminal"),
        ),
        "ood",
        "iql",
    )
    plain = Cell(Arm("defaults"), "ood", "iql")
    where = subdirs(ctx, [authors, variant, plain])
    assert where[authors] == where[variant] != where[plain]
    assert re.fullmatch(r"ood/iql-[0-9a-f]{12}", where[plain])
    assert (ROOT / "results" / "runs" / f"{where[plain]}_seed0" / "results.json").exists()


def test_missing_runs_become_one_multirun_per_arm():
    ctx = _context()
    arm = Arm("tv", ("penalty=tv",), algos=("disa_iql",))
    todo = [(Cell(arm, "ood", "disa_iql"), s, Path(f"r{s}")) for s in (0, 1)]
    todo += [
        (Cell(Arm("defaults"), t, a), 0, Path("x"))
        for t in ("in_dist", "ood")
        for a in ("iql", "bc")
    ]
    (tv, *rest) = commands(ctx, todo, "parallel", 2)
    assert tv[0] == "tv" and "penalty=tv" in tv[1] and "penalty=count" not in tv[1]
    assert "hydra.sweep.subdir=${run_subdir:}" in tv[1] and "seed=0" in tv[1]
    assert [c for _, c in rest][0][4:6] == ["algo=iql,bc", "task=in_dist,ood"]


def test_contrasts_read_with_one_wording(tmp_path):
    def cell(arm: str, values: list[float]) -> CellRuns:
        runs = [
            Run(k, tmp_path / arm / str(k), {"success_rate": v}, [], 0.0, {})
            for k, v in enumerate(values)
        ]
        return CellRuns(arm, "ood", "bc", runs)

    cells = {
        (c.arm, "ood", "bc"): c
        for c in (cell("a", [0.9, 0.91, 0.92]), cell("b", [0.8, 0.81, 0.82]), cell("c", [0.9]))
    }
    r = Results(_context(), cells, 2000, tmp_path)
    d = r.contrast(Contrast.diff("a - b", ("a", "bc"), ("b", "bc")), "ood", SUCCESS)
    assert d.mean == pytest.approx(10.0) and verdict(d) == "CI excludes 0"
    same = r.contrast(
        Contrast.diff_of_diffs("x", ("a", "bc"), ("b", "bc"), ("a", "bc"), ("b", "bc")),
        "ood",
        SUCCESS,
    )
    assert same is None  # every cell cancels: nothing is resampled
    one = r.diff(r.cell("c", "ood", "bc"), r.cell("b", "ood", "bc"), SUCCESS)
    assert verdict(one) == "one seed on a side: no CI"
    assert verdict(r.diff(r.cell("a", "ood", "bc"), r.cell("a", "ood", "bc"), SUCCESS)) == "missing"


def test_precision_report_of_synthetic_runs(tmp_path):
    """bf16 beside fp32: the table row, the difference's CI, the GEMM paths counted from the
    runs' results.json, a cell without runs on a side left out and named."""
    from disa_iql.study.specs.precision import Precision

    def cell(arm: str, task: str, values: list[float], gemms: str | None = None) -> CellRuns:
        runs = []
        for k, v in enumerate(values):
            path = tmp_path / arm / task / str(k)
            path.mkdir(parents=True)
            (path / "results.json").write_text(json.dumps({"bf16_gemms": gemms} if gemms else {}))
            runs.append(
                Run(k, path, {"success_rate": v}, [], 10.0, {"experiment": {"steps": 1000}})
            )
        return CellRuns(arm, task, "bc", runs, [] if values else [0, 1])

    cells = [
        cell("fp32", "in_dist", [0.90, 0.92]),
        cell("bf16", "in_dist", [0.91, 0.93], "native"),
        cell("fp32", "ood", [0.8, 0.9]),
        cell("bf16", "ood", []),
    ]
    r = Results(None, {(c.arm, c.task, c.algo): c for c in cells}, 2000, tmp_path)
    text = "\n".join(Precision().report(r))
    row = next(ln for ln in text.splitlines() if ln.startswith("| in_dist | BC | success |"))
    assert row == (
        "| in_dist | BC | success | 91.0 [90.0, 92.0] | 92.0 [91.0, 93.0] "
        "| +1.0 [-1.0, +3.0] | 2 / 2 | 100 / 100 |"
    )
    assert "| ood |" not in text  # no bf16 run: not in the table
    assert "In all 1 compared metrics the CI of bf16 - fp32 includes 0" in text
    assert "The bf16 runs' GEMMs: 2 runs native." in text


def test_a_dry_run_names_the_missing_runs_and_projects_their_wall_time(tmp_path):
    from disa_iql.study.runner import dry_run

    ctx = _context()
    done, todo = Cell(Arm("a"), "ood", "bc"), Cell(Arm("b"), "ood", "bc")
    runs = [Run(k, tmp_path / str(k), {}, [], 60.0, {}) for k in (0, 1)]
    found = {
        ("a", "ood", "bc"): CellRuns("a", "ood", "bc", runs),
        ("b", "ood", "bc"): CellRuns("b", "ood", "bc", [], [0, 1]),
    }
    text = dry_run(ctx, [done, todo], {done: "ood/bc-x", todo: "ood/bc-y"}, found, n_jobs=2)
    assert "b | ood | BC | ood/bc-y | 0 finished, missing seeds [0, 1]" in text
    # two missing runs at the median 60 s of BC's finished ones, two at a time: 1 min
    assert text.endswith("2 cells, 2 missing runs; projected wall time 1.0 min at 2 jobs at a time")
