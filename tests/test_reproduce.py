"""`make reproduce-tables` / `make ablate-penalties`: statistics, tables, the readings, configs,
and the smoke profile end to end (datasets from the shipped checkpoint, the grid as one Hydra
multirun, report, LaTeX and figures), including the reuse of finished datasets and runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from cli_helpers import run_module, run_module_subprocess
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from disa_iql.reproduce.config import register_reproduce_configs
from disa_iql.study.launch import (
    StudyError,
    existing_dataset,
    multirun_jobs,
    training_command,
    training_commands,
)
from disa_iql.study.records import CellRuns, Run
from disa_iql.study.registry import load_builtin
from disa_iql.study.results import Results
from disa_iql.study.specs.tables import reading, table
from disa_iql.study.stats import bootstrap_ci
from disa_iql.train.app import CONFIG_DIR


@pytest.fixture(autouse=True)
def reproduce_schemas() -> None:
    """The reproduce app's schemas in Hydra's ConfigStore, whatever ran before in this worker
    (an in-process CLI test restores the store; nothing here imports the app itself)."""
    load_builtin()
    register_reproduce_configs()


NUMBER = r"-?\d+(\.\d+)?"
CELL = re.compile(rf"^{NUMBER} \[{NUMBER}, {NUMBER}\]$")


def cell_runs(task: str, algo: str, success: list[float]) -> CellRuns:
    """Synthetic finished runs with the given success rates (one per seed)."""
    runs = []
    for seed, s in enumerate(success):
        metrics = {"success_rate": s, "average_return": 40 * s, "average_steps": 150 - 100 * s}
        runs.append(Run(seed, Path(task, f"{algo}_seed{seed}"), metrics, [], 0.0, {}))
    return CellRuns("defaults", task, algo, runs)


def _results(cells: list[CellRuns], out: Path) -> Results:
    return Results(None, {(c.arm, c.task, c.algo): c for c in cells}, 2000, out)


def test_bootstrap_ci_mean_and_bounds():
    one = bootstrap_ci(np.array([0.7]))
    assert (one.mean, one.low, one.high, one.n) == (0.7, 0.7, 0.7, 1)
    est = bootstrap_ci(np.array([0.0, 1.0]), samples=20_000)
    assert est.mean == 0.5
    # resampled means of two values are 0, 0.5 or 1 with probabilities 1/4, 1/2, 1/4
    assert (est.low, est.high) == (0.0, 1.0)
    est = bootstrap_ci(np.array([0.2, 0.4, 0.6]))
    assert est.mean == pytest.approx(0.4)
    assert 0.2 <= est.low < est.mean < est.high <= 0.6
    assert bootstrap_ci(np.array([0.2, 0.4, 0.6])) == est  # seeded: reproducible
    with pytest.raises(ValueError, match="non-finite"):
        bootstrap_ci(np.array([0.1, np.nan]))


def _table(columns: list[CellRuns], out: Path) -> list[str]:
    lines = table(_results(columns, out), "ood", columns, out, "table2_ood", False)
    return [ln for ln in lines if ln.startswith("|")]


def test_paper_table_markdown_and_latex_hold_ours_and_the_paper(tmp_path):
    columns = [cell_runs("ood", a, [0.5, 0.6, 0.7]) for a in ("bc", "cql", "iql", "disa_iql")]
    markdown = "\n".join(_table(columns, tmp_path))
    assert markdown.splitlines()[0] == "| | BC | CQL | IQL | DiSA-IQL |"
    ours = markdown.splitlines()[2].split("|")[2:-1]
    assert [c.strip().split(" ")[0] for c in ours] == ["60.0"] * 4
    assert all(CELL.match(c.strip()) for c in ours)
    assert "| success rate (%), paper | 58.8 | 33.2 | 75.8 | 91.2 |" in markdown
    assert "| average steps, paper | 86 | 118 | 76 | 59 |" in markdown
    latex = (tmp_path / "table2_ood.tex").read_text()
    assert "\\begin{tabular}{lrrrr}" in latex and "\\label{tab:ood}" in latex
    assert "success rate (\\%), paper & 58.8 & 33.2 & 75.8 & 91.2 \\\\" in latex
    columns[1].missing = [3, 4]  # a partial column says how many seeds finished
    assert _table(columns, tmp_path)[0] == "| | BC | CQL (3 of 5 seeds) | IQL | DiSA-IQL |"


def test_reading_states_reproduced_and_not_reproduced_pairs(tmp_path):
    success = {
        "bc": [0.90, 0.92, 0.94],
        "cql": [0.95, 0.96, 0.97],
        "iql": [0.50, 0.70, 0.60],
        "disa_iql": [0.99, 1.0, 0.98],
    }
    cells = [cell_runs("in_dist", algo, values) for algo, values in success.items()]
    text = "\n".join(reading(_results(cells, tmp_path), "in_dist", cells))
    assert "**4 of the paper's 6 pairwise success-rate orderings reproduced**, 4 of them" in text
    assert "ours DiSA-IQL > CQL > BC > IQL; paper DiSA-IQL > BC > IQL > CQL (different" in text
    assert re.search(
        r"DiSA-IQL above IQL \(paper 100\.0 vs 93\.3 %\): reproduced \(99\.0 vs 60\.0 %, "
        r"difference \+39\.0 \[\+\d+\.\d, \+\d+\.\d\]: CI excludes 0\)",
        text,
    )
    assert re.search(
        r"BC above CQL \(paper 99\.2 vs 65\.8 %\): \*\*not reproduced\*\* \(92\.0 vs 96\.0 %, "
        r"difference -4\.0 \[-\d\.\d, -\d\.\d\]: CI excludes 0\)",
        text,
    )
    assert "DiSA-IQL -1.0, BC -7.2, IQL -33.3, CQL +30.2" in text


def test_one_seed_cells_print_no_interval_and_resolve_nothing(tmp_path):
    columns = [cell_runs("ood", a, [s]) for a, s in (("bc", 0.91), ("iql", 0.935))]
    ours = _table(columns, tmp_path)[2]
    assert ours == "| success rate (%), ours | 91.0 | 93.5 |"  # no [91.0, 91.0]
    text = "\n".join(reading(_results(columns, tmp_path), "ood", columns))
    assert (
        "IQL above BC (paper 75.8 vs 58.8 %): reproduced (93.5 vs 91.0 %, difference +2.5: one "
        "seed on a side: no CI)" in text
    )
    assert "0 of them resolved" in text and "CI excludes" not in text


def test_grid_progress_counts_the_jobs_of_every_multirun(monkeypatch, capsys):
    from disa_iql.study import runner

    two_by_two = [
        "python",
        "-m",
        "disa_iql.train",
        "-m",
        "algo=bc,iql",
        "task=in_dist,ood",
        "seed=0",
        "seeds=[0,1,2]",
        "hydra/launcher=basic",
    ]
    three = ["python", "-m", "disa_iql.train", "-m", "algo=disa_iql", "penalty=count,tv,kl"]
    assert (multirun_jobs(two_by_two), multirun_jobs(three)) == (4, 3)
    ran = []

    def fake_run(command):
        ran.append(command)
        if command is three:
            raise StudyError("exited with status 1")

    monkeypatch.setattr(runner, "run_command", fake_run)
    steps = [("tables", two_by_two), ("ablation", three)]
    monkeypatch.setattr(runner, "commands", lambda *args: steps)
    runner.train(None, [], "basic", 1)
    out = capsys.readouterr().out
    assert ran == [two_by_two, three]
    assert "[grid] multirun 1/2 (tables): training jobs 1-4 of 7" in out
    assert "[grid] multirun 2/2 (ablation): training jobs 5-7 of 7" in out
    assert "ablation failed: exited with status 1; going on" in out
    assert "[grid] 1 of 2 multiruns (7 training jobs) ended without error" in out


def test_existing_dataset_reuses_a_match_and_refuses_a_foreign_one(tmp_path):
    assert not existing_dataset(tmp_path / "none", 10, "abc")
    path = tmp_path / "ds"
    path.mkdir()
    with pytest.raises(StudyError, match="no finished dataset"):
        existing_dataset(path, 10, "abc")
    metadata = {
        "complete": True,
        "n_episodes": 10,
        "behavior": {"kind": "checkpoint", "sha256": "abc"},
    }
    (path / "metadata.json").write_text(json.dumps(metadata))
    assert existing_dataset(path, 10, "abc")
    with pytest.raises(StudyError, match="holds 10 episodes but the profile asks for 20"):
        existing_dataset(path, 20, "abc")
    with pytest.raises(StudyError, match="another behaviour policy"):
        existing_dataset(path, 10, "def")


@pytest.mark.parametrize("profile", ["smoke", "demo", "default", "paper"])
def test_profiles_compose_into_one_training_multirun(profile):
    load_builtin()  # the study group (reproduce.yaml's default study)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        # unstacked (profile.stack_seeds=false): one multirun per penalty group
        cfg = compose("reproduce", overrides=[f"profile={profile}", "profile.stack_seeds=false"])
        with pytest.raises(ConfigCompositionException, match="profile.seedz"):
            compose("reproduce", overrides=[f"profile={profile}", "profile.seedz=[0]"])
    p = cfg.profile
    commands = training_commands(
        p,
        Path("runs"),
        "parallel",
        2,
        tasks=list(p.tasks),
        algos=list(p.algos),
        penalty=p.penalty,
        seeds=list(p.seeds),
    )
    plain = [a for a in p.algos if a != "disa_iql"]
    swept = [next(a for a in c if a.startswith("algo=")) for c in commands]
    assert swept == [f"algo={','.join(plain)}", "algo=disa_iql"]  # penalty= for DiSA only
    assert [any(a.startswith("penalty=") for a in c) for c in commands] == [False, True]
    command = commands[-1]
    assert command[2:4] == ["disa_iql.train", "-m"] and "task=in_dist,ood" in command
    assert f"seed={','.join(map(str, p.seeds))}" in command
    assert "hydra/launcher=parallel" in command and "hydra.launcher.n_jobs=2" in command
    assert "hydra.sweep.subdir=${run_subdir:}" in command  # each run in its config's directory
    grid = {"tasks": ["ood"], "algos": ["bc"], "penalty": None, "seeds": [0]}
    slurm = training_command(p, Path("runs"), "slurm", 2, **grid)
    assert "hydra/launcher=slurm" in slurm and not any("n_jobs" in a for a in slurm)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        swept = ("hydra.", "algo=", "task=", "seed=", "penalty=")
        fixed = [a for a in command[4:] if not a.startswith(swept)]
        train = compose("train", overrides=[*fixed, "algo=cql_fast", "task=ood", "seed=0"])
    assert train.task.dataset.endswith(f"{Path(p.data_dir).name}/ood")
    assert train.experiment.name == p.experiment


def _reproduce(tmp_path: Path, *args: str, capture: pytest.CaptureFixture | None = None) -> str:
    """The output of the reproduction CLI on the smoke profile under ``tmp_path``: in this
    process with ``capture`` (a test's ``capfd``: the training children write to the file
    descriptors), else in a new one, as a user runs it; a non-zero exit fails the test."""
    paths = [
        f"profile.data_dir={tmp_path / 'data'}",
        f"runs_dir={tmp_path / 'runs'}",
        f"profile.results_dir={tmp_path / 'results'}",
    ]
    argv = ["profile=smoke", *paths, "n_jobs=2", *args]
    env = {"WANDB_SILENT": "true"}
    if capture is None:
        result = run_module_subprocess(
            "disa_iql.reproduce", argv, cwd=tmp_path, env=env, timeout=900
        )
    else:
        result = run_module("disa_iql.reproduce", argv, capture, cwd=tmp_path, env=env)
    assert result.code == 0, result.output[-4000:]
    return result.output


def _table_cells(report: str, title: str) -> list[str]:
    """The cells of our rows in the table of ``report`` under the heading ``## <title>...``."""
    section = report.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and ", ours |" in ln]
    return [c.strip() for row in rows for c in row.split("|")[2:-1]]


#: the title of each table of the tables study, and its LaTeX file
TABLES = {
    "table1_in_dist": "Table I:",
    "table2_ood": "Table II:",
    "table2_ood_halves": "Table II by",
}


def test_tiny_reproduction_end_to_end(tmp_path, capfd):
    """The reproduction CLI's fast check: datasets, one training multirun (BC, one seed, both
    tasks, tiny sizes), the report with its tables, figures and printed progress. The whole
    grid, stacked seeds, the reuse of finished runs and the ablation: the slow test below."""
    tiny = [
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
    grid = [
        "profile.algos=[bc]",
        "profile.seeds=[0]",
        "profile.episodes=16",
        "launcher=basic",
        "profile.train_overrides=[" + ",".join(f"'{o}'" for o in tiny) + "]",
    ]
    output = _reproduce(tmp_path, *grid, capture=capfd)
    results = tmp_path / "results" / "tables"
    report = (results / "REPORT.md").read_text()
    for stem, n_cells in (("table1_in_dist", 3), ("table2_ood", 3), ("table2_ood_halves", 6)):
        cells = _table_cells(report, TABLES[stem])
        assert len(cells) == n_cells and all(re.fullmatch(NUMBER, c) for c in cells), cells
        assert (results / f"{stem}.tex").read_text().count("ours &") == n_cells
    assert "Ours: one seed per cell, so no confidence interval." in report
    assert output.count("data generate --multirun dataset=in_dist,ood ") == 1  # one process
    assert "[grid] multirun 1/1 (defaults): training jobs 1-2 of 2" in output
    assert re.search(r"in_dist_bc_seed0: success \d+\.\d %, return", output)
    assert re.search(r"ood_bc_seed0: success \d+\.\d % \(seen \d+\.\d, unseen", output)
    assert "UserWarning" not in output
    for figure in ("goal_regions", "training_curves", "trajectories"):
        png = results / "figures" / f"{figure}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{figure}.png" in report


@pytest.mark.slow  # the whole smoke grid; test_tiny_reproduction_end_to_end is the fast check
def test_smoke_profile_end_to_end_then_reuse_then_ablation(tmp_path):
    output = _reproduce(tmp_path)
    results = tmp_path / "results" / "tables"
    report = (results / "REPORT.md").read_text()
    for title in ("Table I: in-distribution", "Table II: out-of-distribution", "Table II by half"):
        assert title in report and title in output  # the tables are also the printed summary
    for stem, n_cells in (("table1_in_dist", 12), ("table2_ood", 12), ("table2_ood_halves", 24)):
        cells = _table_cells(report, TABLES[stem])
        assert len(cells) == n_cells and all(CELL.match(c) for c in cells), cells
        latex = (results / f"{stem}.tex").read_text()
        assert latex.count("ours &") == n_cells // 4 and "missing" not in latex
        assert "\\toprule" in latex
    assert "paper | 99.2 | 65.8 | 93.3 | 100.0 |" in report  # the paper's values beside ours
    assert "Success-rate ordering: ours" in report and "Reading:" in report
    assert "by `python -m disa_iql.reproduce profile=smoke" in report
    for figure in ("goal_regions", "training_curves", "trajectories"):
        png = results / "figures" / f"{figure}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{figure}.png" in report
    runs = [json.loads(ln) for ln in (results / "runs.jsonl").read_text().splitlines()]
    assert len(runs) == 16 and {r["seed"] for r in runs} == {0, 1}
    assert all("unseen_success_rate" in r["metrics"] for r in runs if r["task"] == "ood")
    assert not any(k.startswith(("left_", "right_")) for r in runs for k in r["metrics"])
    # stacked seeds (profile.stack_seeds): CQL, which samples inside its loss, runs apart
    assert "algo=iql,bc task=in_dist,ood seed=0 'seeds=[0,1]'" in output
    assert (
        "algo=disa_iql penalty=count" in output
        and "algo=cql_fast task=in_dist,ood seed=0,1" in output
    )

    again = _reproduce(tmp_path)  # datasets and all 16 runs are found: nothing is launched
    assert again.count("present (40 episodes), reused") == 2
    assert "[grid]" not in again and "disa_iql.train" not in again

    output = _reproduce(tmp_path, "what=ablation")  # count: the tables' run, found, not retrained
    ablation = (tmp_path / "results" / "ablation" / "REPORT.md").read_text()
    assert "[grid] multirun 1/1 " in output and "penalty=none,tv,kl,chi2,wasserstein" in output
    rows = [
        ln
        for ln in ablation.splitlines()
        if re.match(r"\| (none|count|tv|kl|chi2|wasserstein) \|", ln)
    ]
    assert [r.split("|")[1].strip() for r in rows] == [
        "none",
        "count",
        "tv",
        "kl",
        "chi2",
        "wasserstein",
    ]
    # the smoke profile's ablation has one seed (profile.studies.ablation): means alone, no CI
    assert all(re.fullmatch(NUMBER, c.strip()) for r in rows for c in r.split("|")[2:-1]), rows
    png = tmp_path / "results" / "ablation" / "figures" / "ablation.png"
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_laptop_schedule_sets_every_learning_rate_and_cql_fast_samples_ten_actions():
    from disa_iql.train.config import apply_experiment_learning_rate

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        iql = compose("train", overrides=["experiment=laptop", "algo=iql"])
        cql = compose("train", overrides=["experiment=laptop", "algo=cql_fast"])
        default = compose("train", overrides=["algo=disa_iql"])
    apply_experiment_learning_rate(iql)
    assert (iql.algo.lr_actor, iql.algo.lr_qvalue, iql.algo.lr_value) == (3e-4, 3e-4, 3e-4)
    assert (cql.algo.name, cql.algo.num_random, cql.algo.min_q_weight) == ("cql", 10, 0.5)
    apply_experiment_learning_rate(default)  # learning_rate: null keeps the algo's rates
    assert (default.algo.lr_actor, default.algo.lr_value) == (1e-4, 1e-4)


def test_algo_overrides_give_that_algo_a_multirun_of_its_own():
    load_builtin()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        p = compose(
            "reproduce",
            overrides=[
                "profile=default",
                '+profile.algo_overrides.cql_fast=["algo.precision=fp32"]',
            ],
        ).profile
    commands = training_commands(
        p,
        Path("runs"),
        "parallel",
        2,
        tasks=list(p.tasks),
        algos=list(p.algos),
        penalty=p.penalty,
        seeds=list(p.seeds),
        overrides=("protocol=authors",),
    )
    swept = [next(a for a in c if a.startswith("algo=")) for c in commands]
    assert swept == ["algo=iql,bc", "algo=disa_iql", "algo=cql_fast"]
    assert [c[-1] for c in commands] == ["protocol=authors"] * 2 + ["algo.precision=fp32"]
    assert all("protocol=authors" in c for c in commands)


def test_stack_seeds_gives_each_stackable_job_all_its_seeds():
    load_builtin()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        p = compose("reproduce", overrides=["profile=default"]).profile
    assert p.stack_seeds  # the default profile's choice (BENCHMARKS.md)
    commands = training_commands(
        p,
        Path("runs"),
        "parallel",
        2,
        tasks=list(p.tasks),
        algos=list(p.algos),
        penalty=p.penalty,
        seeds=list(p.seeds),
    )
    swept = [next(a for a in c if a.startswith("algo=")) for c in commands]
    assert swept == ["algo=iql,bc", "algo=disa_iql", "algo=cql_fast"]  # CQL samples: alone
    for command in commands[:2]:
        assert "seed=0" in command and "seeds=[0,1,2]" in command
    assert "seed=0,1,2" in commands[2] and not any(a.startswith("seeds=") for a in commands[2])
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        fixed = [a for a in commands[1][4:] if not a.startswith(("hydra.", "penalty=", "task="))]
        assert list(compose("train", overrides=fixed).seeds) == [0, 1, 2]


def test_bf16_on_a_cpu_that_emulates_it_is_named_before_the_grid(monkeypatch):
    from disa_iql.study import launch as grid

    load_builtin()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        p = compose("reproduce", overrides=["profile=default"]).profile
    monkeypatch.setattr(grid.torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(grid, "native_cpu_bf16", lambda: False)
    assert grid.emulated_bf16(p, list(p.algos)) == ["cql_fast"]  # algo=cql_fast's default
    p.algo_overrides = {"cql_fast": ["algo.precision=fp32"]}
    assert grid.emulated_bf16(p, list(p.algos)) == []
    p.train_overrides = ["experiment.precision=bf16"]
    assert grid.emulated_bf16(p, ["iql", "cql_fast"]) == ["iql", "cql_fast"]
    monkeypatch.setattr(grid, "native_cpu_bf16", lambda: True)
    assert grid.emulated_bf16(p, ["cql"]) == []


@pytest.mark.parametrize("what", ["tables", pytest.param("shifts", marks=pytest.mark.slow)])
def test_report_only_without_runs_writes_nothing(tmp_path, capsys, what):
    results = tmp_path / "results"
    (results / what).mkdir(parents=True)
    (results / what / "REPORT.md").write_text("the committed report")
    args = [
        "profile=smoke",
        f"what={what}",
        f"runs_dir={tmp_path / 'empty'}",
        f"profile.results_dir={results}",
        "report_only=true",
    ]
    result = run_module("disa_iql.reproduce", args, capsys, cwd=tmp_path)
    assert result.code != 0 and "no finished run of this study under" in result.err
    assert (results / what / "REPORT.md").read_text() == "the committed report"
    written = [p.relative_to(results) for p in results.rglob("*")]
    assert written == [Path(what), Path(what, "REPORT.md")]
