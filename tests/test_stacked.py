"""Seed-stacked training: S seeds in one vmapped job follow their single-seed runs."""

from __future__ import annotations

import csv

import pytest
import torch
from loss_batches import make_batch
from omegaconf import OmegaConf
from tensordict import TensorDict
from test_train import RUN_FILES
from train_helpers import compose_train, read_json, tiny_overrides, train_cli

from disa_iql.algorithms import ALGORITHMS, Algorithm, make_algorithm
from disa_iql.algorithms.stacked import StackedAlgorithm
from disa_iql.train.app import run
from disa_iql.train.checkpoint import LATEST, _to_cpu, load_checkpoint
from disa_iql.train.config import ConfigError, seed_run_dirs
from disa_iql.train.loop import SimulatedFailure

SEEDS = (3, 5, 8)
#: the algorithms that draw nothing inside their loss, and what each exercises
DETERMINISTIC = {
    "bc": {},
    "iql": {},
    "iql_sequential": {"update_order": "sequential"},  # one vmapped pass per term
    "disa_count": {"penalty": {"name": "count", "alpha_0": 0.5}},
    "disa_wasserstein": {"penalty": {"name": "wasserstein", "alpha_0": 0.5}},  # func.grad
    "disa_ensemble": {"penalty": {"name": "ensemble", "num_critics": 5}},  # the K critics
}


def _cfg(name: str) -> dict:
    algo = {
        "disa_count": "disa_iql",
        "disa_wasserstein": "disa_iql",
        "disa_ensemble": "disa_iql",
        "iql_sequential": "iql",
    }.get(name, name)
    cfg = OmegaConf.to_container(OmegaConf.structured(ALGORITHMS[algo].config))
    cfg.update(hidden_sizes=[32, 32], **DETERMINISTIC.get(name, {}))
    if algo == "cql":
        cfg.update(num_random=4)
    return cfg


def _members(name: str) -> list[Algorithm]:
    """One algorithm per seed, each built after ``torch.manual_seed(seed)`` as a run is."""
    members = []
    for seed in SEEDS:
        torch.manual_seed(seed)
        members.append(make_algorithm(_cfg(name), 7, 3))
    return members


def _batches(step: int) -> list[TensorDict]:
    return [make_batch(batch=16, seed=100 * step + k, obs=7, act=3) for k in range(len(SEEDS))]


def _state(algo: Algorithm) -> dict:
    return {
        "loss": _to_cpu(algo.loss.state_dict()),
        "optimizer": _to_cpu(algo.optimizer.state_dict()),
    }


def _assert_same_state(a: dict, b: dict, atol: float = 1e-5) -> None:
    for key in a["loss"]:
        torch.testing.assert_close(a["loss"][key], b["loss"][key], atol=atol, rtol=1e-4)
    sa, sb = a["optimizer"], b["optimizer"]
    assert sa["param_groups"] == sb["param_groups"]
    assert sa["state"].keys() == sb["state"].keys()
    for i in sa["state"]:
        for key, value in sa["state"][i].items():
            torch.testing.assert_close(value, sb["state"][i][key], atol=atol, rtol=1e-4)


@pytest.mark.parametrize("name", list(DETERMINISTIC))
def test_stacked_seeds_follow_their_single_seed_runs(name):
    singles, stacked = _members(name), StackedAlgorithm.of(_members(name))
    for step in range(3):
        batches = _batches(step)
        out = stacked.update(torch.stack(batches))
        assert out.batch_size == torch.Size([len(SEEDS)])
        for k, single in enumerate(singles):
            ref = single.update(batches[k])
            for key, value in ref.items():  # every logged term, seed by seed
                torch.testing.assert_close(out[key][k], value, atol=1e-5, rtol=1e-4)
    for single, member in zip(singles, stacked.members, strict=True):
        _assert_same_state(_state(single), _state(member))
        obs = TensorDict(observation=torch.randn(4, 7), batch_size=[4])
        torch.testing.assert_close(  # the member's actor (its evaluation policy) reads its slice
            member.actor(obs.clone())["action"],
            single.actor(obs.clone())["action"],
            atol=1e-5,
            rtol=1e-4,
        )


def test_stacked_seeds_resume_from_their_member_checkpoints():
    """Member states written after 2 steps, loaded into a fresh stack, continue as the
    uninterrupted stack does."""
    running = StackedAlgorithm.of(_members("disa_count"))
    for step in range(2):
        running.update(torch.stack(_batches(step)))
    saved = [_state(member) for member in running.members]
    resumed = StackedAlgorithm.of(_members("disa_count"))
    for member, state in zip(resumed.members, saved, strict=True):
        member.loss.load_state_dict(state["loss"])
        member.optimizer.load_state_dict(state["optimizer"])
    batch = torch.stack(_batches(2))
    torch.testing.assert_close(running.update(batch.clone()), resumed.update(batch.clone()))
    for a, b in zip(running.members, resumed.members, strict=True):
        _assert_same_state(_state(a), _state(b), atol=0)


def test_stacked_seeds_keep_independent_initialisations():
    stacked = StackedAlgorithm.of(_members("iql"))
    weight = stacked.params.get(
        ("actor_network_params", "module", "0", "module", "0", "0", "weight")
    )
    assert weight.shape[0] == len(SEEDS)
    assert not torch.equal(weight[0], weight[1])


def test_cql_which_samples_inside_its_loss_is_refused():
    with pytest.raises(ValueError, match="cql is not stackable.*one per job"):
        StackedAlgorithm.of(_members("cql"))


def test_nan_in_one_seeds_batch_is_named():
    stacked = StackedAlgorithm.of(_members("iql"))
    batch = torch.stack(_batches(0))
    batch["observation"][1, 3, 0] = float("nan")
    with pytest.raises(ValueError, match="observation.*NaN"):
        stacked.update(batch)


def test_members_of_different_configs_are_refused():
    torch.manual_seed(0)
    with pytest.raises(ValueError, match="one algorithm config"):
        StackedAlgorithm.of([make_algorithm(_cfg("iql"), 7, 3), make_algorithm(_cfg("bc"), 7, 3)])


# --- the training app: seeds=[...] in one job -------------------------------------------


def _rows(path):
    return read_json(path / "metrics.json")


def test_a_stacked_job_writes_each_seeds_single_seed_run(tiny_dataset, tiny_run, tmp_path):
    stacked = run(compose_train(tiny_dataset, "seeds=[0,1]", algo="iql"), tmp_path / "iql_seed0")
    assert stacked["seed"] == 0 and stacked["stacked_seeds"] == [0, 1]
    for seed in (0, 1):
        single_dir = tiny_run("iql", *([f"seed={seed}"] if seed else []))
        single = read_json(single_dir / "results.json")
        run_dir = tmp_path / f"iql_seed{seed}"
        for name in RUN_FILES:
            assert (run_dir / name).is_file(), name
        config = read_json(run_dir / "config.json")
        assert config == read_json(single_dir / "config.json")  # the same run, seeds: []
        assert read_json(run_dir / "results.json")["seed"] == seed
        for mine, ref in zip(_rows(run_dir), _rows(single_dir), strict=True):
            assert mine.keys() == ref.keys()
            for key in (k for k in ref if k.startswith("loss_")):
                assert mine[key] == pytest.approx(ref[key], rel=1e-3, abs=1e-4), (seed, key)
        assert set(single["metrics"]) == set(read_json(run_dir / "results.json")["metrics"])
    assert _rows(tmp_path / "iql_seed0") != _rows(tmp_path / "iql_seed1")  # independent seeds


@pytest.mark.slow  # the single-seed resume and the member checkpoints above are the fast checks
def test_a_stacked_job_resumes_bit_identically(tiny_dataset, tmp_path):
    args = ("seeds=[0,1]",)
    full = run(compose_train(tiny_dataset, *args, algo="iql"), tmp_path / "full" / "r_seed0")
    crashed = compose_train(tiny_dataset, *args, "experiment.fail_at_step=130", algo="iql")
    with pytest.raises(SimulatedFailure):
        run(crashed, tmp_path / "resumed" / "r_seed0")
    for seed in (0, 1):
        ckpt = tmp_path / "resumed" / f"r_seed{seed}" / "checkpoints" / LATEST
        assert load_checkpoint(ckpt)["step"] == 100
    resumed = run(compose_train(tiny_dataset, *args, algo="iql"), tmp_path / "resumed" / "r_seed0")
    assert resumed["resumed_from"] == 100 and resumed["metrics"] == full["metrics"]
    for seed in (0, 1):
        assert _rows(tmp_path / "resumed" / f"r_seed{seed}") == _rows(
            tmp_path / "full" / f"r_seed{seed}"
        )


@pytest.mark.slow  # two more runs; the stacked member checkpoints are checked in-process above
def test_a_stacked_seed_resumes_alone_and_mixed_steps_are_refused(tiny_dataset, tmp_path):
    crashed = compose_train(tiny_dataset, "seeds=[0,1]", "experiment.fail_at_step=60", algo="bc")
    with pytest.raises(SimulatedFailure):
        run(crashed, tmp_path / "bc_seed0")
    alone = run(compose_train(tiny_dataset, "seed=1", algo="bc"), tmp_path / "bc_seed1")
    assert alone["resumed_from"] == 50 and "stacked_seeds" not in alone
    with pytest.raises(
        ConfigError, match=r"same step, but their checkpoints are at steps \[0, 50\]"
    ):
        run(compose_train(tiny_dataset, "seeds=[0,2]", algo="bc"), tmp_path / "bc_seed0")
    # seed 0 is at step 50 still, seed 2 fresh: nothing was written for seed 2
    assert not (tmp_path / "bc_seed2" / "config.json").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (("seeds=[1,2]",), "seed=0 must be one of them: add seed=1"),
        (("seeds=[0,0]",), "repeats a seed"),
        (("seeds=[0,1]", "algo.num_random=4"), "cql is not stackable"),
    ],
)
def test_bad_stacked_seeds_are_refused(tiny_dataset, tmp_path, overrides, message):
    algo = "cql" if "algo.num_random=4" in overrides else "iql"
    with pytest.raises((ConfigError, ValueError), match=message):
        run(compose_train(tiny_dataset, *overrides, algo=algo), tmp_path / f"{algo}_seed0")


def test_each_seed_of_a_job_has_the_run_directory_of_its_single_seed_run(tmp_path):
    job = tmp_path / "ood" / "disa_iql_count_seed0"
    assert seed_run_dirs(job, 0, []) == [job]
    assert seed_run_dirs(job, 0, [0, 3]) == [job, tmp_path / "ood" / "disa_iql_count_seed3"]
    with pytest.raises(ConfigError, match="must end in _seed<seed>"):
        seed_run_dirs(tmp_path / "my_run", 0, [0, 1])


@pytest.mark.slow  # the CLI: the summary callback lists every seed (seed_run_dirs above)
def test_a_stacked_multirun_lists_every_seed_in_its_summary(tiny_dataset, tmp_path):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        *tiny_overrides(tiny_dataset, "experiment.steps=50", algo="bc"),
        "seeds=[0,1]",
        f"hydra.sweep.dir={sweep}",
    ]
    output = train_cli(args, tmp_path).communicate(timeout=400)[0]
    with (sweep / "summary.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["seed"], r["status"]) for r in rows) == [("0", "ok"), ("1", "ok")], output


def test_a_loss_marked_stackable_that_samples_is_named():
    members = _members("iql")
    for member in members:
        member.loss.forward = lambda td, loss=member.loss: {"loss_x": torch.rand(())}
    stacked = StackedAlgorithm.of(members)
    with pytest.raises(TypeError, match="iql's loss draws random numbers.*stackable=False"):
        stacked.update(torch.stack(_batches(0)))
