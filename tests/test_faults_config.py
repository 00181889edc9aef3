"""Fault injection, config side (issue 13 items 3, 6, 7): every invalid hyperparameter fails
before any work with one line naming the key, its range and the fix."""

from __future__ import annotations

import pytest
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli

from disa_iql.errors import ConfigError
from disa_iql.train.app import run
from disa_iql.validation import HALF_OPEN_UNIT, OPEN_UNIT, POSITIVE, Bound
from tests.train_helpers import compose_train, tiny_overrides

#: (algo, override, message fragment)
BAD_VALUES = [
    ("iql", "algo.expectile=0", "algo.expectile=0.0 is out of range: it must be in (0, 1)"),
    ("iql", "algo.expectile=1.5", "algo.expectile=1.5 is out of range"),
    ("iql", "algo.lr_actor=-1", "algo.lr_actor=-1.0 is out of range: it must be > 0"),
    ("iql", "experiment.learning_rate=0", "experiment.learning_rate=0.0 is out of range"),
    ("bc", "algo.lr_actor=0", "algo.lr_actor=0.0 is out of range"),
    ("iql", "algo.gamma=2.0", "algo.gamma=2.0 is out of range: it must be in (0, 1]"),
    ("iql", "algo.temperature=-3", "algo.temperature=-3.0 is out of range"),
    ("iql", "algo.num_qvalue_nets=0", "algo.num_qvalue_nets=0 is out of range: it must be >= 1"),
    (
        "disa_iql",
        "penalty=tv algo.penalty.c=-1",
        "algo.penalty.c=-1.0 is out of range: it must be >= 0",
    ),
    ("disa_iql", "algo.penalty.alpha_0=-0.1", "algo.penalty.alpha_0=-0.1 is out of range"),
    ("disa_iql", "penalty=kl algo.penalty.rho_max=0", "algo.penalty.rho_max=0.0 is out of range"),
    ("disa_iql", "algo.penalty.num_states=0", "algo.penalty.num_states=0.0 is out of range"),
    ("iql", "experiment.learning_rate=nan", "experiment.learning_rate=nan is not a finite"),
    ("disa_iql", "algo.penalty.alpha_0=nan", "algo.penalty.alpha_0=nan is not a finite number"),
    ("iql", "algo.expectile=nan", "algo.expectile=nan is not a finite number"),
    ("iql", "algo.gamma=inf", "algo.gamma=inf is not a finite number"),
    ("iql", "algo.hidden_sizes=[0]", "algo.hidden_sizes=[0] is out of range: it must be >= 1"),
    ("iql", "algo.hidden_sizes=[32,-1]", "algo.hidden_sizes=[32, -1] is out of range"),
    ("iql", "algo.tau=-0.5", "algo.tau=-0.5 is out of range: it must be in (0, 1]"),
    ("iql", "algo.tau=0", "algo.tau=0.0 is out of range"),
    ("cql", "algo.num_random=0", "algo.num_random=0 is out of range"),
    ("cql", "algo.min_q_weight=-1", "algo.min_q_weight=-1.0 is out of range: it must be >= 0"),
    ("cql", "algo.alpha_init=0", "algo.alpha_init=0.0 is out of range"),
    ("iql", "experiment.steps=0", "experiment.steps=0 is out of range: it must be >= 1"),
    ("iql", "experiment.batch_size=0", "experiment.batch_size=0 is out of range"),
    ("disa_iql", "counts.num_tables=0", "counts.num_tables=0 is out of range"),
    ("disa_iql", "counts.target_median=0", "counts.target_median=0.0 is out of range"),
]


@pytest.mark.parametrize(("algo", "override", "message"), BAD_VALUES)
def test_invalid_hyperparameter_fails_before_any_work(
    tiny_dataset, tmp_path, algo, override, message
):
    cfg = compose_train(tiny_dataset, *override.split(), algo=algo)
    with pytest.raises(ConfigError) as err:
        run(cfg, tmp_path / "run")
    text = str(err.value)
    assert message in text and ("fix the override" in text or "set it to a finite" in text)
    assert not (tmp_path / "run").exists()  # nothing written


def test_batch_larger_than_the_dataset_is_refused(tiny_dataset, tmp_path):
    cfg = compose_train(tiny_dataset, "experiment.batch_size=100000", algo="bc")
    with pytest.raises(ConfigError, match=r"batch_size=100000 is larger than dataset .*"):
        run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_defaults_of_every_algorithm_and_penalty_pass(tiny_dataset, tmp_path):
    from disa_iql.train.config import validate

    for algo in ("bc", "cql", "iql", "td3_bc"):
        cfg = compose_train(tiny_dataset, algo=algo)
        validate(cfg, tiny_dataset)
    for penalty in ("none", "count", "tv", "kl", "chi2", "wasserstein", "ensemble"):
        validate(compose_train(tiny_dataset, f"penalty={penalty}"), tiny_dataset)


@pytest.mark.parametrize(
    ("bound", "inside", "outside", "text"),
    [
        (POSITIVE, [1e-12, 5.0], [0.0, -1.0], "> 0"),
        (OPEN_UNIT, [1e-9, 0.5, 1 - 1e-9], [0.0, 1.0, 2.0], "in (0, 1)"),
        (HALF_OPEN_UNIT, [1e-9, 1.0], [0.0, 1.5], "in (0, 1]"),
        (Bound(1.0, low_open=False), [1, 7], [0, -3], ">= 1"),
    ],
)
def test_bound(bound, inside, outside, text):
    assert all(bound.holds(v) for v in inside) and not any(bound.holds(v) for v in outside)
    assert str(bound) == text


# SUBPROCESS (slow): the same commands in new processes; the in-process runs are the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_cli_prints_one_line_not_a_traceback(tiny_dataset, tmp_path, capsys, in_process):
    args = tiny_overrides(tiny_dataset, "algo.expectile=1.5")
    env = {"WANDB_SILENT": "true", "HYDRA_FULL_ERROR": "0"}
    result = run_cli(in_process, "disa_iql.train", args, capsys, cwd=tmp_path, env=env)
    assert result.code == 2 and "Traceback" not in result.output
    assert "error: algo.expectile=1.5 is out of range" in result.output
    env["HYDRA_FULL_ERROR"] = "1"
    result = run_cli(in_process, "disa_iql.train", args, capsys, cwd=tmp_path, env=env)
    assert result.code != 0 and "Traceback" in result.output  # HYDRA_FULL_ERROR=1: the trace


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["/etc/passwd"], "/etc/passwd"),
        (["/nonexistent/latest.pt"], "/nonexistent/latest.pt"),
    ],
)
def test_evaluate_cli_bad_checkpoint_is_one_line(args, message, capsys):
    from disa_iql.train.evaluate import main as evaluate_main

    with pytest.raises(SystemExit) as exit_info:
        evaluate_main([*args, "--device", "cpu"])
    lines = capsys.readouterr().err.splitlines()  # (an unverified-load warning, then) one error
    assert exit_info.value.code == 2 and lines[-1].startswith("error: ") and message in lines[-1]
    assert not any("Traceback" in line for line in lines) and len(lines) <= 2


@pytest.mark.parametrize("flag", ["--goals", "--max-steps"])
def test_evaluate_cli_refuses_non_positive_counts(flag, capsys):
    from disa_iql.train.evaluate import main as evaluate_main

    with pytest.raises(SystemExit) as exit_info:
        evaluate_main(["x.pt", flag, "0"])
    assert exit_info.value.code == 2 and "must be an integer >= 1, got 0" in capsys.readouterr().err
