"""``protocol=standard|authors`` and the attribution study: each switch changes exactly what
it names (configs composed for real, a real dataset batch, the loss against hand
computations), the switches together turn one protocol into the other, the study's rows and
jobs, its report on synthetic runs, and a smoke attribution end to end."""

from __future__ import annotations

import copy
import functools
import json
import re
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from loss_batches import build, make_batch, make_nets
from omegaconf import OmegaConf
from test_reproduce import _reproduce
from torchrl.objectives import IQLLoss
from train_helpers import compose_train

from disa_iql.data import Preprocess, open_dataset
from disa_iql.losses import DiSAIQLLoss, FusedIQLLoss
from disa_iql.penalties import CountPenalty, PenaltyInputs
from disa_iql.study.launch import algo_name
from disa_iql.study.records import CellRuns, Run
from disa_iql.study.results import Results
from disa_iql.study.specs.attribution import (
    CQL_SWITCHES,
    SWITCH_NAMES,
    SWITCHES,
    Row,
    reading,
    study_rows,
    switches_of,
    task_tables,
)
from disa_iql.train.app import CONFIG_DIR, run
from disa_iql.train.runkey import flatten as _flatten
from disa_iql.train.runkey import resolved, run_subdir


def _config(algo: str, *overrides: str) -> dict:
    """The resolved train config of ``algo=<algo> *overrides`` (as a run records it); a copy
    of the one composed first (the tests compose the same protocols many times)."""
    return copy.deepcopy(_composed(algo, *overrides))


@functools.cache
def _composed(algo: str, *overrides: str) -> dict:
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[f"algo={algo}", *overrides])
    return OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)


def _diff(a: dict, b: dict) -> set[str]:
    fa, fb = _flatten(a), _flatten(b)
    return {k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k)}


def _keys(overrides: tuple[str, ...]) -> set[str]:
    return {o.split("=", 1)[0] for o in overrides}


def _applies(switch, algo: str) -> bool:
    return switch in switches_of(algo_name(algo))


@pytest.mark.parametrize("algo", ["iql", "disa_iql", "bc", "cql", "cql_fast"])
def test_all_switches_turn_one_protocol_into_the_other(algo):
    authors, standard = _config(algo, "protocol=authors"), _config(algo, "protocol=standard")
    applied = switches_of(algo_name(algo))
    on = [o for s in applied for o in s.authors]
    off = [o for s in applied for o in s.standard]
    assert _config(algo, "protocol=standard", *on) == authors
    assert _config(algo, "protocol=authors", *off) == standard
    assert _diff(authors, standard) == {k for s in applied for k in _keys(s.authors)}


@pytest.mark.parametrize("switch", SWITCHES, ids=lambda s: s.name)
@pytest.mark.parametrize("algo", ["iql", "disa_iql"])
def test_each_switch_changes_exactly_what_it_names(switch, algo):
    for protocol, flipped in (("authors", switch.standard), ("standard", switch.authors)):
        row = Row(protocol, switch)
        base = _config(algo, f"protocol={protocol}")
        if not _applies(switch, algo):  # the row's runs of this algorithm are the protocol's
            assert row.overrides(algo) == (f"protocol={protocol}",)
            arms = row.arm(["iql", "disa_iql"]), Row(protocol).arm(["iql", "disa_iql"])
            assert arms[0].overrides_of(algo) == arms[1].overrides_of(algo)
            continue
        assert row.overrides(algo) == (f"protocol={protocol}", *flipped)
        assert _diff(base, _config(algo, *row.overrides(algo))) == _keys(flipped)


@pytest.mark.parametrize("switch", CQL_SWITCHES, ids=lambda s: s.name)
def test_each_cql_switch_changes_exactly_what_it_names(switch):
    for protocol, flipped in (("authors", switch.standard), ("standard", switch.authors)):
        base = _config("cql", f"protocol={protocol}")
        assert _diff(base, _config("cql", f"protocol={protocol}", *flipped)) == _keys(flipped)


@pytest.mark.slow  # a run of the app; the CQL switches are built and checked above
def test_authors_cql_trains_through_the_app(tiny_dataset, tmp_path):
    """``algo=cql protocol=authors`` end to end: r / 50, terminal time limits, the max-Q
    backup and a Lagrange alpha' that grows from 1 in the logged metrics."""
    cfg = compose_train(tiny_dataset, "protocol=authors", algo="cql")
    results = run(cfg, tmp_path)
    assert results["preprocess"] == {
        "observation": "raw",
        "reward": "authors_cql",
        "time_limit": "terminal",
    }
    algo = OmegaConf.load(tmp_path / "config.yaml").algo
    assert algo.max_q_backup and algo.with_lagrange
    logged = [row["alpha_prime"] for row in results_rows(tmp_path) if "alpha_prime" in row]
    assert logged and all(b > a for a, b in zip([1.0, *logged], logged, strict=False))


def results_rows(run_dir: Path) -> list[dict]:
    return json.loads((run_dir / "metrics.json").read_text())


@pytest.mark.parametrize(
    ("algo", "switch", "expected"),
    [
        ("iql", "reward", lambda r: (r + 1) / 2),
        ("cql", "cql_reward", lambda r: r / 50),
    ],
)
def test_reward_switch_alone_gives_the_authors_rewards_and_nothing_else(
    tiny_dataset, algo, switch, expected
):
    reward = next(s for s in switches_of(algo) if s.name == switch)
    standard = _config(algo, "protocol=standard")["preprocess"]
    flipped = _config(algo, "protocol=standard", *reward.authors)["preprocess"]
    ds = open_dataset(tiny_dataset)
    batches = []
    for prep in (standard, flipped):
        rb = ds.replay_buffer(
            64, generator=torch.Generator().manual_seed(0), preprocess=Preprocess.from_config(prep)
        )
        batches.append(rb.sample())
    base, authors = batches
    raw = ds.data[authors["index"]]
    torch.testing.assert_close(authors["next", "reward"], expected(raw["next", "reward"]))
    for key in base.keys(True, True):
        if key != ("next", "reward"):
            torch.testing.assert_close(authors[key], base[key], rtol=0, atol=0)


def test_time_limit_switch_alone_ends_the_bootstrap_at_time_outs(tiny_dataset):
    switch = next(s for s in SWITCHES if s.name == "time_limit")
    prep = _config("iql", "protocol=standard", *switch.authors)["preprocess"]
    ds = open_dataset(tiny_dataset)
    rb = ds.replay_buffer(
        256, generator=torch.Generator().manual_seed(0), preprocess=Preprocess.from_config(prep)
    )
    batch = rb.sample()
    raw = ds.data[batch["index"]]
    expected = raw["next", "terminated"] | raw["next", "truncated"]
    assert raw["next", "truncated"].any()
    assert torch.equal(batch["next", "terminated"], expected)


def test_q_function_switch_by_hand():
    nets, batch = make_nets(), make_batch(batch=16)
    loss = build(
        FusedIQLLoss, nets, q_estimate="mean_online", qvalue_fit="ensemble_mean", reduction="none"
    )
    with torch.no_grad():  # perturb the online critics so online != target
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(0.05 * torch.randn_like(p))
    out = loss(batch.clone())
    with torch.no_grad():
        q = torch.stack(
            [_q(loss, params, batch) for params in loss.qvalue_network_params.unbind(0)]
        )
        actor, _, value_net = nets
        v = value_net(batch.clone())["state_value"].squeeze(-1)
        next_v = value_net(batch["next"].clone())["state_value"].squeeze(-1)
        r = batch["next", "reward"].squeeze(-1)
        not_term = 1 - batch["next", "terminated"].squeeze(-1).float()
        target = r + 0.99 * not_term * next_v
        mean_q = q.mean(0)
        log_prob = actor.get_dist(batch.clone()).log_prob(batch["action"])
    torch.testing.assert_close(out["loss_qvalue"], (mean_q - target) ** 2)
    torch.testing.assert_close(out["loss_value"], IQLLoss.loss_value_diff(mean_q - v, 0.7))
    expected_actor = -(torch.exp(3.0 * (mean_q - v)).clamp_max(100) * log_prob)
    torch.testing.assert_close(out["loss_actor"], expected_actor)
    with pytest.raises(ValueError, match="q_estimate='max'; valid: min_target, mean_online"):
        build(FusedIQLLoss, nets, q_estimate="max")


def _q(loss, params, batch):
    with params.to_module(loss.qvalue_network):
        return loss.qvalue_network(batch.clone())["state_action_value"].squeeze(-1)


def test_penalty_switch_is_the_constant_alpha_and_reads_no_counts():
    values = torch.tensor([1.0, 2.0, 9.0, 100.0])
    inputs = PenaltyInputs(count=values, next_value=torch.zeros(4))
    authors = CountPenalty(kl_form=True, unit_counts=True)
    assert not authors.requires_count
    torch.testing.assert_close(authors(PenaltyInputs(None, torch.zeros(4))), torch.ones(4))
    kl = CountPenalty(kl_form=True)
    torch.testing.assert_close(kl(inputs), torch.sqrt(2 / (values + 1)))
    paper = CountPenalty()
    assert paper.requires_count
    torch.testing.assert_close(paper(inputs), torch.log(values) / values)
    with pytest.raises(ValueError, match="log1p and kl_form"):
        CountPenalty(kl_form=True, log1p=True)


def test_alpha_schedule_switch_sets_the_horizon_not_the_run_length():
    nets = make_nets()
    penalty = CountPenalty(kl_form=True, unit_counts=True)
    loss = build(DiSAIQLLoss, nets, penalty=penalty, total_steps=1_000_000)
    loss.schedule_step.fill_(20_000)
    assert loss.alpha == pytest.approx(0.1 * (1 - 0.02))
    out = loss(make_batch(batch=8).exclude("visit_count"))
    assert out["penalty"].item() == pytest.approx(0.098)
    cfg = _config("disa_iql", "protocol=authors", "experiment.steps=500")
    assert cfg["algo"]["alpha_horizon"] == 1_000_000 and cfg["algo"]["total_steps"] == 500


def test_study_rows_and_their_runs():
    rows = study_rows(list(SWITCH_NAMES), reverse=True)
    assert [r.label for r in rows[:3]] == ["authors", "standard", "authors, penalty standard"]
    assert rows[-1].label == "standard, time_limit authors" and len(rows) == 2 + 2 * 6
    arms = [r.arm(["iql", "disa_iql"]) for r in rows]
    iql = {a.overrides_of("iql") for a in arms}
    assert iql == {
        ("protocol=authors",),
        ("protocol=standard",),
        ("protocol=authors", "preprocess.reward=scale"),
        ("protocol=authors", "preprocess.time_limit=truncation"),
        ("protocol=standard", "preprocess.reward=authors"),
        ("protocol=standard", "preprocess.time_limit=terminal"),
    }
    # one run per config: `authors` with the reward standard has the time limit of `standard`
    # with the time limit authors', and the reverse (4 configs, trained once each)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        dirs = {
            run_subdir(resolved(compose("train", overrides=["algo=iql", "task=ood", *o])))
            for o in iql
        }
    assert len(dirs) == 4
    assert len({a.overrides_of("disa_iql") for a in arms}) == len(rows)
    with pytest.raises(ValueError, match="unknown \\['rewards'\\]"):
        study_rows(["rewards"], reverse=False)


def _runs(row: Row, algo: str, success: list[float]) -> CellRuns:
    """Runs where the study finds them: those of the row's config (IQL's may be shared)."""

    def metrics(s: float) -> dict[str, float]:
        return {
            "success_rate": s,
            "unseen_success_rate": s - 0.02,
            "average_return": 40 * s,
            "average_steps": 150 - 100 * s,
        }

    where = Path(algo, *row.overrides(algo))
    runs = [
        Run(seed, where / f"seed{seed}", metrics(s), [], 0.0, {}) for seed, s in enumerate(success)
    ]
    return CellRuns(row.label, "ood", algo, runs)


def test_reading_names_the_switch_that_carries_the_gain(tmp_path):
    algos = ["iql", "disa_iql"]
    temperature = next(s for s in SWITCHES if s.name == "actor_temperature")
    reward = next(s for s in SWITCHES if s.name == "reward")
    rows = [Row("authors"), Row("standard"), Row("authors", temperature), Row("authors", reward)]
    values = [
        ([0.90, 0.91, 0.92], [0.97, 0.98, 0.99]),  # (IQL, DiSA-IQL) of each row
        ([0.95, 0.96, 0.97], [0.95, 0.96, 0.97]),
        ([0.90, 0.91, 0.92], [0.90, 0.91, 0.92]),
        ([0.80, 0.85, 0.90], [0.87, 0.92, 0.97]),
    ]
    cells = {}
    for row, (iql, disa) in zip(rows, values, strict=True):
        for algo, v in (("iql", iql), ("disa_iql", disa)):
            cells[(row.label, "ood", algo)] = _runs(row, algo, v)
    r = Results(None, cells, 2000, tmp_path)
    text = "\n".join(reading(r, "ood", rows, algos))
    assert "`authors`: DiSA-IQL - IQL success +7.0 [+5.7, +8.3] (CI excludes 0)" in text
    assert "`authors, actor_temperature standard`: the gain changes by -7.0" in text
    assert re.search(r"`authors, reward standard`: the gain changes by \+0\.0 .*not resolved", text)
    assert (
        "removes part of the `authors` gain (CI of the change below 0): `actor_temperature`."
        in text
    )
    assert "IQL all goals: ours 91.0 [90.0, 92.0], the fork 95.1" in text and "outside" in text
    tables = "\n".join(task_tables(r, "ood", rows, algos))
    assert "| authors | 91.0 [90.0, 92.0] | 98.0 [97.0, 99.0] | +7.0 [+5.7, +8.3] |" in tables
    cells[("standard", "ood", "disa_iql")].missing = [3, 4]  # a partial cell says so
    tables = "\n".join(task_tables(r, "ood", rows, algos))
    assert "| standard | 96.0 [95.0, 97.0] | 96.0 [95.0, 97.0] (3 of 5 seeds) |" in tables
    cells[("authors", "ood", "disa_iql")] = _runs(rows[0], "disa_iql", [0.97])
    cells[("authors", "ood", "disa_iql")].missing = [1, 2]  # one seed on a side: no CI
    tables = "\n".join(task_tables(r, "ood", rows, algos))
    assert "| 97.0 (1 of 3 seeds) | +6.0, one seed on a side: no CI |" in tables
    text = "\n".join(reading(r, "ood", rows, algos))
    assert "success +6.0, one seed on a side: no CI;" in text
    assert "Gain, all goals" not in text  # no CI to hold the fork's gain against
    assert "`authors, actor_temperature standard`: the gain changes by -6.0 points, one" in text


@pytest.mark.slow  # the study end to end; its rows, jobs and reading are checked above
def test_smoke_attribution_end_to_end(tmp_path):
    study = ("study=attribution", "study.switches=[q_function,reward]", "study.seeds=[0]")
    output = _reproduce(tmp_path, *study)
    results = tmp_path / "results" / "attribution"
    report = (results / "REPORT.md").read_text()
    assert "missing" not in report
    for label in (
        "authors",
        "standard",
        "authors, q_function standard",
        "authors, reward standard",
    ):
        assert f"| {label} |" in report and f"| {label} |" in output
    assert "protocol=authors algo.q_estimate=min_target algo.qvalue_fit=per_member" in output
    png = results / "figures" / "attribution_ood.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = (results / "runs.jsonl").read_text().splitlines()
    assert len(runs) == 4 * 2  # 4 rows x 2 algorithms x 1 seed
    runs = sorted(p.parent.name for p in (tmp_path / "runs").rglob("results.json"))
    assert len(runs) == 3 + 4  # IQL: authors, standard, reward; DiSA-IQL: every row
    again = _reproduce(tmp_path, *study, "report_only=true")
    assert "| authors |" in again and "Reading:" in again


def _iql(**fields):
    from disa_iql.algorithms import make_algorithm
    from disa_iql.algorithms.iql import IQLConfig

    cfg = OmegaConf.to_container(
        OmegaConf.structured(IQLConfig(hidden_sizes=[32, 32], **fields)), enum_to_str=True
    )
    torch.manual_seed(0)
    return make_algorithm(cfg, 11, 5)


def _params(algo, network: str) -> list[torch.Tensor]:
    params = getattr(algo.loss, f"{network}_network_params")
    return [p.detach().clone() for p in params.values(True, True)]


def _same(a, b, network: str) -> bool:
    pairs = zip(_params(a, network), _params(b, network), strict=True)
    return all(torch.equal(x, y) for x, y in pairs)


def test_sequential_update_steps_v_on_the_updated_q_and_the_actor_on_both():
    batch = make_batch(batch=64).exclude("visit_count")
    joint = _iql(q_estimate="mean_online")
    seq = _iql(q_estimate="mean_online", update_order="sequential")
    assert seq.sequential_terms == ("loss_qvalue", "loss_value", "loss_actor")
    assert _same(joint, seq, "value") and _same(joint, seq, "actor")  # same initialisation
    # by hand: one step per term, each on a fresh pass over the networks updated so far
    manual = _iql(q_estimate="mean_online")
    for term in seq.sequential_terms:
        manual._step(manual.loss(batch.clone())[term])
    joint.update(batch.clone())
    seq.update(batch.clone())
    assert all(_same(seq, manual, name) for name in ("qvalue", "value", "actor"))
    # Q sees the same networks as in the joint step; V sees the new Q, the actor the new V
    assert _same(seq, joint, "qvalue") and not _same(seq, joint, "value")
    assert not _same(seq, joint, "actor")


def test_extra_row_changes_the_penalised_algorithm_only():
    rows = study_rows(["reward"], reverse=False, extra=[["algo.update_order=sequential"]])
    row = rows[-1]
    assert row.label == "authors + update_order=sequential" and row.is_variant
    assert row.overrides("disa_iql") == ("protocol=authors", "algo.update_order=sequential")
    assert row.overrides("iql") == ("protocol=authors",)
    arm = row.arm(["iql", "disa_iql"])
    assert arm.overrides_of("disa_iql") == ("protocol=authors", "algo.update_order=sequential")
    assert arm.overrides_of("iql") == Row("authors").arm(["iql", "disa_iql"]).overrides_of("iql")
    cfg = _config("disa_iql", *row.overrides("disa_iql"))
    assert cfg["algo"]["update_order"] == "sequential"
