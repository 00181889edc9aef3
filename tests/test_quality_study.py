"""The data-quality study's spec: its grid (arms, tasks, dataset paths), its report from
synthetic runs (tables, ESS, figure) and its rliable aggregate against hand-computable cases."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from disa_iql.study.aggregate import aggregate_table, score_matrices
from disa_iql.study.records import CellRuns, Run
from disa_iql.study.results import Results
from disa_iql.study.spec import SUCCESS
from disa_iql.study.specs.quality import Quality, QualityOptions

CONF = str(Path(__file__).resolve().parents[1] / "conf")
TASKS = ["in_dist", "ood", "quarter"]


def _ctx(**options) -> SimpleNamespace:
    opts = OmegaConf.structured(QualityOptions(study="quality", **options))
    return SimpleNamespace(options=opts, tasks=TASKS, algos=["iql", "bc"], report_only=True)


def test_grid_arms_tasks_and_dataset_paths():
    arms = {a.label: a for a in Quality().arms(_ctx())}
    assert list(arms) == [
        *(
            f"{q}{v}"
            for q in ("expert", "medium", "medium-replay", "medium-expert")
            for v in ("", ", ensemble", ", return_range")
        ),
    ]
    assert arms["expert"].overrides == () and arms["expert"].tasks == ("ood", "quarter")
    assert arms["medium-replay"].tasks == ("in_dist", "ood", "quarter")
    assert arms["medium"].overrides == ("task.dataset=${data_dir}/${task.name}-medium",)
    ensemble = arms["medium-expert, ensemble"]
    assert ensemble.algos == ("disa_iql",) and ensemble.overrides[-1] == "penalty=ensemble"


def test_the_dataset_override_resolves_per_task(tmp_path):
    override = next(a for a in Quality().arms(_ctx()) if a.label == "medium").overrides[0]
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=["task=quarter", f"data_dir={tmp_path}", override])
    assert cfg.task.dataset == f"{tmp_path}/quarter-medium"


def _run(path: Path, seed: int, success: float, ess: float | None) -> Run:
    path.mkdir(parents=True)
    rows = [] if ess is None else [{"step": s, "weight_ess": ess} for s in (100, 200, 300, 400)]
    (path / "metrics.json").write_text(json.dumps(rows))
    metrics = {
        "success_rate": success,
        "seen_success_rate": success,
        "unseen_success_rate": success / 2,
    }
    return Run(seed, path, metrics, [], 0.0, {})


def _results(tmp_path: Path, rates: dict[str, float]) -> Results:
    """IQL, BC and DiSA-IQL (ensemble) on ood x (expert, medium), 3 seeds; success
    ``rates[algo] + 0.01 * seed`` (medium: 0.2 lower), ESS 0.5 for the IQL family."""
    cells = {}
    for q, drop in (("expert", 0.0), ("medium", 0.2)):
        for arm, algo in ((q, "iql"), (q, "bc"), (f"{q}, ensemble", "disa_iql")):
            key = "ensemble" if algo == "disa_iql" else algo
            runs = [
                _run(
                    tmp_path / arm / algo / str(k),
                    k,
                    rates[key] - drop + 0.01 * k,
                    None if algo == "bc" else 0.5,
                )
                for k in range(3)
            ]
            cells[(arm, "ood", algo)] = CellRuns(arm, "ood", algo, runs)
    ctx = _ctx(qualities=["expert", "medium"])
    ctx.tasks, ctx.algos = ["ood"], ["iql", "bc"]
    return Results(ctx, cells, 200, tmp_path / "out")


def test_report_of_synthetic_runs(tmp_path):
    r = _results(tmp_path, {"iql": 0.8, "bc": 0.6, "ensemble": 0.9})
    text = "\n".join(Quality().report(r))
    rows = {}  # (data, algorithm) -> the cells of the ood table
    for ln in text.split("## Aggregate")[0].splitlines():
        if ln.startswith("| ") and "---" not in ln:
            data, algo, *rest = (x.strip() for x in ln.split("|")[1:-1])
            rows[(data, algo)] = rest
    assert rows[("expert", "IQL")][0].startswith("81.0 [80.0, 82.0]")  # all goals
    assert rows[("medium", "IQL")][2].startswith("30.5")  # unseen: half of 61 %
    assert rows[("medium", "BC")][-1] == "-" and rows[("expert", "IQL")][-1] == "0.5"
    assert ("medium", "DiSA-IQL (ensemble)") in rows
    assert rows[("medium", "IQL (return_range)")][0] == "not run"
    assert (r.out / "figures" / "quality.png").read_bytes()[:4] == b"\x89PNG"


def test_aggregate_by_hand(tmp_path):
    """Every DiSA-IQL run beats every IQL run and every BC run loses to all: P(X > IQL) is 1
    and 0 with zero-width CIs; the IQM of 3 seeds x 2 cells is the mean of its middle half."""
    r = _results(tmp_path, {"iql": 0.8, "bc": 0.6, "ensemble": 0.9})
    cells = {
        (label, "ood", q): r.cell(q + suffix, "ood", algo)
        for label, algo, suffix in Quality().rows(r)
        for q in ("expert", "medium")
    }
    scores = score_matrices(r, cells, SUCCESS)
    assert set(scores) == {"IQL", "BC", "DiSA-IQL (ensemble)"}  # IQL (return range): no runs
    assert scores["IQL"].shape == (3, 2)
    np.testing.assert_allclose(scores["IQL"][:, 1], [60.0, 61.0, 62.0])
    text = "\n".join(aggregate_table(r, cells, SUCCESS, "IQL"))
    # IQL's 6 scores 60, 61, 62, 80, 81, 82: the middle half (scipy's trim of 25 % on each
    # side of 6 values drops 1 each) is 61, 62, 80, 81
    assert f"| IQL | {np.mean([61, 62, 80, 81]):.1f} [" in text
    assert "| DiSA-IQL (ensemble) |" in text and "| 1.00 [1.00, 1.00] |" in text
    assert "| BC |" in text and "| 0.00 [0.00, 0.00] |" in text


def test_aggregate_uses_only_cells_where_everyone_has_the_seeds(tmp_path):
    r = _results(tmp_path, {"iql": 0.8, "bc": 0.6, "ensemble": 0.9})
    r.cells[("medium", "ood", "bc")].runs.pop()
    cells = {
        (label, "ood", q): r.cell(q + suffix, "ood", algo)
        for label, algo, suffix in Quality().rows(r)
        for q in ("expert", "medium")
    }
    assert score_matrices(r, cells, SUCCESS)["IQL"].shape == (3, 1)
