"""The d3rlpy cross-check without d3rlpy: the worker's numpy preprocessing (hand-computed
values, d3rlpy's episode / transition semantics emulated) and algorithm settings, the study's
runs found by their settings and data quality, its tables and the exported-policy adapter;
with ``.venv-crosscheck`` (``make crosscheck``; skipped without it), one tiny real TD3+BC
run of the worker (slow tier: ``-m slow``)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
#: the interpreter with d3rlpy (``make crosscheck``)
D3RLPY_PYTHON = ROOT / ".venv-crosscheck" / "bin" / "python"


def _load(name: str):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


worker = _load("d3rlpy_worker")


# ----------------------------------------------------------------------------- worker


def _fake(r_min=-0.5, r_max=1.5):
    """3 episodes: 2 steps terminated, 3 steps truncated, 1 step terminated (obs_dim 2)."""
    episode = np.array([0, 0, 1, 1, 1, 2])
    obs = np.arange(12, dtype=np.float32).reshape(6, 2)
    next_obs = obs + 100.0
    terminated = np.array([0, 1, 0, 0, 0, 1], bool)[:, None]
    truncated = np.array([0, 0, 0, 0, 1, 0], bool)[:, None]
    arrays = {
        "observation": obs,
        "action": np.array(
            [[0.5, 0.0], [0.0, 1.0], [1.0, -1.0], [0.25, 0.5], [0.75, -0.5], [0.5, 0.0]], np.float32
        ),
        "episode": episode,
        "next/observation": next_obs,
        "next/reward": np.array([-0.5, 1.5, 0.0, 0.5, 1.0, 0.25], np.float32)[:, None],
        "next/done": terminated | truncated,
        "next/terminated": terminated,
        "next/truncated": truncated,
    }
    metadata = {
        "normalization": {
            "action_low": [0.0, -1.0],
            "action_high": [1.0, 1.0],
            "reward_min": r_min,
            "reward_max": r_max,
            "obs_mean": [1.0, 2.0],
            "obs_std": [2.0, 0.0],
        }
    }
    return metadata, arrays


def _d3rlpy_transitions(data):
    """d3rlpy 2.8.1's ``EpisodeGenerator`` + ``BasicTransitionPicker``, emulated: episodes end
    at ``terminals | timeouts``; an episode that is not terminated has size - 1 transitions;
    the next observation is the next row (zeros after a terminal one)."""
    ends = np.flatnonzero(np.logical_or(data["terminals"], data["timeouts"]))
    out, start = [], 0
    for end in ends:
        rows = np.arange(start, end + 1)
        terminated = bool(data["terminals"][end])
        count = len(rows) if terminated else len(rows) - 1
        for j in range(count):
            i = rows[j]
            last = terminated and j == len(rows) - 1
            nxt = np.zeros_like(data["observations"][i]) if last else data["observations"][i + 1]
            out.append(
                (
                    data["observations"][i],
                    data["actions"][i],
                    data["rewards"][i, 0],
                    nxt,
                    float(last),
                )
            )
        start = end + 1
    return out, len(ends)


def test_unit_actions_by_hand():
    got = worker.unit_actions(
        np.array([[0.5, 0.0], [0.0, 1.0], [1.0, -1.0], [0.25, 0.5]]), [0.0, -1.0], [1.0, 1.0]
    )
    c = 1 - 1e-5
    np.testing.assert_allclose(got, [[0, 0], [-c, c], [c, -c], [-0.5, 0.5]], atol=1e-7)
    assert got.dtype == np.float32


@pytest.mark.parametrize(
    ("mode", "expected"),
    [
        ("minmax", [-1.0, -0.5, 1.0]),
        ("scale", [-0.25, 0.0, 0.75]),
        ("authors", [0.25, 0.5, 1.25]),
        ("raw", [-0.5, 0.0, 1.5]),
    ],
)
def test_reward_modes_by_hand(mode, expected):
    got = worker.transform_reward(np.array([[-0.5], [0.0], [1.5]]), mode, -0.5, 1.5)
    np.testing.assert_allclose(got[:, 0], expected, atol=1e-7)
    assert got.dtype == np.float32 and got.shape == (3, 1)


def test_reward_errors():
    with pytest.raises(ValueError, match="empty"):
        worker.transform_reward(np.zeros(3), "scale", 1.0, 1.0)
    with pytest.raises(ValueError, match="unknown reward mode"):
        worker.transform_reward(np.zeros(3), "zscore", 0.0, 1.0)


def test_standardisation_stats_by_hand():
    metadata, _ = _fake()
    mean, std = worker.observation_stats(metadata)
    np.testing.assert_array_equal(mean, [1.0, 2.0])
    np.testing.assert_array_equal(std, np.array([2.0, 1e-6], np.float32))  # 0 clamped
    np.testing.assert_allclose(
        worker.standardize([[3.0, 2.0], [-1.0, 2.0]], mean, std), [[1.0, 0.0], [-1.0, 0.0]]
    )


def test_truncation_mode_bootstraps_with_an_extra_row():
    metadata, arrays = _fake()
    data = worker.build_arrays(metadata, arrays, "scale", "truncation")
    # one extra row after the truncated episode (rows 2-4), holding its last next observation
    np.testing.assert_array_equal(data["terminals"], [0, 1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(data["timeouts"], [0, 0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(data["real"], [1, 1, 1, 1, 1, 0, 1])
    np.testing.assert_array_equal(data["observations"][5], arrays["next/observation"][4])
    np.testing.assert_array_equal(data["actions"][5], [0, 0])
    np.testing.assert_array_equal(data["episode_lengths"], [2, 3, 1])
    np.testing.assert_allclose(data["rewards"][:, 0], [-0.25, 0.75, 0, 0.25, 0.5, 0, 0.125])
    transitions, n_episodes = _d3rlpy_transitions(data)
    assert n_episodes == 3 and len(transitions) == 6  # every transition kept
    terminal = [t[4] for t in transitions]
    assert terminal == [0, 1, 0, 0, 0, 1]
    # the truncated episode's last transition bootstraps from its true next observation
    np.testing.assert_array_equal(transitions[4][3], arrays["next/observation"][4])
    np.testing.assert_array_equal(transitions[2][3], arrays["observation"][3])


def test_terminal_mode_ends_every_episode():
    metadata, arrays = _fake()
    data = worker.build_arrays(metadata, arrays, "minmax", "terminal")
    np.testing.assert_array_equal(data["terminals"], [0, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(data["timeouts"], np.zeros(6))
    assert data["observations"].shape == (6, 2) and data["real"].all()
    np.testing.assert_allclose(data["rewards"][:, 0], [-1, 1, -0.5, 0, 0.5, -0.25])
    transitions, n_episodes = _d3rlpy_transitions(data)
    assert n_episodes == 3 and [t[4] for t in transitions] == [0, 1, 0, 0, 1, 1]


def test_episode_boundaries_must_match_done():
    metadata, arrays = _fake()
    arrays["episode"] = np.array([0, 0, 0, 1, 1, 2])
    with pytest.raises(ValueError, match="disagrees"):
        worker.build_arrays(metadata, arrays, "raw", "truncation")


@pytest.mark.parametrize("time_limit", ["truncation", "terminal"])
def test_real_dataset_transitions_are_ours(tiny_dataset, time_limit):
    """On a real dataset: d3rlpy's emulated transitions are exactly our rows."""
    metadata, arrays = worker.read_dataset(tiny_dataset)
    data = worker.build_arrays(metadata, arrays, "scale", time_limit)
    transitions, n_episodes = _d3rlpy_transitions(data)
    n = metadata["n_transitions"]
    assert len(transitions) == n and n_episodes == len(np.unique(arrays["episode"]))
    truncated = np.asarray(arrays["next/truncated"])[:, 0]
    assert truncated.any()  # the tiny dataset has both kinds of episode ends
    terminal = np.array([t[4] for t in transitions])
    flags = arrays["next/terminated"] if time_limit == "truncation" else arrays["next/done"]
    np.testing.assert_array_equal(terminal, np.asarray(flags)[:, 0])
    norm = metadata["normalization"]
    obs = np.stack([t[0] for t in transitions])
    np.testing.assert_array_equal(obs, arrays["observation"])
    act = np.stack([t[1] for t in transitions])
    np.testing.assert_array_equal(
        act, worker.unit_actions(arrays["action"], norm["action_low"], norm["action_high"])
    )
    reward = np.array([t[2] for t in transitions])
    span = norm["reward_max"] - norm["reward_min"]
    np.testing.assert_allclose(reward, np.asarray(arrays["next/reward"])[:, 0] / span, rtol=1e-6)
    nxt = np.stack([t[3] for t in transitions])
    live = terminal == 0  # where the target bootstraps, it uses our next observation
    np.testing.assert_array_equal(nxt[live], np.asarray(arrays["next/observation"])[live])


@pytest.mark.parametrize("observation", ["standardize", "raw"])
@pytest.mark.parametrize("reward", ["minmax", "scale", "authors", "raw"])
def test_worker_matches_the_library_preprocessing(tiny_dataset, reward, observation):
    """Same numbers as the training library's replay-buffer transform."""
    preprocess = pytest.importorskip("disa_iql.data.preprocess")
    from disa_iql.data import open_dataset

    ds = open_dataset(tiny_dataset)
    td = ds.data[:64].clone()
    prep = preprocess.Preprocess(observation=observation, reward=reward)
    out = preprocess.preprocess_transform(ds.stats, prep)(td)
    metadata, arrays = worker.read_dataset(tiny_dataset)
    data = worker.build_arrays(metadata, arrays, reward, "terminal")
    mean, std = worker.observation_stats(metadata)
    np.testing.assert_allclose(data["rewards"][:64], out["next", "reward"].numpy(), atol=1e-6)
    np.testing.assert_allclose(data["actions"][:64], out["action"].numpy(), atol=1e-6)
    obs = data["observations"][:64]
    expected = worker.standardize(obs, mean, std) if observation == "standardize" else obs
    np.testing.assert_allclose(expected, out["observation"].numpy(), atol=1e-5)


# ----------------------------------------------------------------------------- the study


def _context(study="crosscheck", **options):
    from hydra import compose, initialize_config_dir

    import disa_iql.reproduce.config  # noqa: F401  (the reproduce and profile schemas)
    from disa_iql.study.registry import load_builtin
    from disa_iql.study.runner import CONFIG_DIR
    from disa_iql.study.spec import Context

    load_builtin()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        overrides = [f"study.{k}={v}" for k, v in options.items()]
        cfg = compose("reproduce", overrides=[f"study={study}", *overrides])
    o = cfg.study
    return Context(
        o,
        cfg.profile,
        list(o.tasks or cfg.profile.tasks),
        list(o.algos or cfg.profile.algos),
        list(o.seeds or cfg.profile.seeds),
        "runs",
        ["runs"],
    )


def test_d3rlpy_runs_are_found_by_their_settings_and_ours_are_the_tables_runs():
    from disa_iql.study.runner import RUNNERS, grid, subdirs
    from disa_iql.study.specs.crosscheck import Crosscheck

    ctx = _context()
    cells = grid(Crosscheck().arms(ctx), ctx)
    where = subdirs(ctx, cells)
    store = ROOT / "results" / "runs"
    for cell in cells:  # every committed run of the report: d3rlpy's and ours
        marker = "result.json" if cell.arm.runner == "d3rlpy" else "results.json"
        assert all((store / f"{where[cell]}_seed{s}" / marker).exists() for s in ctx.seeds)
        if cell.arm.runner == "d3rlpy":
            result = json.loads((store / f"{where[cell]}_seed0" / "result.json").read_text())
            assert RUNNERS["d3rlpy"].record_subdir(result) == where[cell]
    std = _context(observation="standardize")
    other = subdirs(std, grid(Crosscheck().arms(std), std))
    assert not set(other.values()) & set(where.values())  # other settings: other runs


def _cells(study, **options):
    """The context of ``study`` and its cells by ``(arm, task, algo)`` with their subdirs."""
    from disa_iql.study.registry import study_spec
    from disa_iql.study.runner import grid, subdirs

    ctx = _context(study, **options)
    cells = grid(study_spec(ctx.options.study).arms(ctx), ctx)
    where = subdirs(ctx, cells)
    return ctx, {(c.arm.label, c.task, c.name): (c, where[c]) for c in cells}


@pytest.fixture(scope="module")
def on_quality():
    """The ``crosscheck_quality`` preset's context and cells (composed once)."""
    return _cells("crosscheck_quality")


def test_the_quality_option_trains_both_sides_on_the_quality_datasets(on_quality):
    from disa_iql.study.specs.crosscheck import dataset_dir

    ctx, cells = on_quality
    assert ctx.tasks == ["ood", "quarter"] and ctx.algos == ["bc", "iql", "td3_bc"]
    assert ctx.seeds == [0, 1, 2] and ctx.options.quality == "medium-replay"
    data = Path(ctx.profile.data_dir).resolve()
    assert dataset_dir(ctx, "quarter") == data / "quarter-medium-replay"
    for (arm, task, algo), (_, subdir) in cells.items():
        if arm == "d3rlpy":
            assert subdir.startswith(f"d3rlpy/{task}-medium-replay/{algo}-")
    _, expert = _cells("crosscheck_quality", quality="expert")
    d3rlpy = {v for (arm, _, _), (_, v) in cells.items() if arm == "d3rlpy"}
    assert not d3rlpy & {v for (arm, _, _), (_, v) in expert.items() if arm == "d3rlpy"}
    ours = {v for (arm, _, _), (_, v) in cells.items() if arm == "ours"}
    assert not ours & {v for (arm, _, _), (_, v) in expert.items() if arm == "ours"}


def test_our_side_on_a_quality_is_the_quality_studys_run_of_that_cell(on_quality):
    """One config, one run: ours of ``crosscheck_quality`` are the quality study's
    ``medium-replay`` cells (TD3+BC with its standardised observations, BC and IQL raw);
    those the quality study finished are committed records (not trained again)."""
    from disa_iql.study.runner import RUNNERS, grid, subdirs
    from disa_iql.study.specs.quality import Quality
    from disa_iql.train.runkey import REPO_ROOT

    ctx, cells = on_quality
    qctx = _context(
        "quality", tasks="[ood,quarter]", algos="[bc,iql,td3_bc]", qualities="[medium-replay]"
    )
    arm = next(a for a in Quality().arms(qctx) if a.label == "medium-replay")
    quality = {(c.task, c.name): v for c, v in subdirs(qctx, grid([arm], qctx)).items()}
    assert len(quality) == 6
    for (task, algo), subdir in quality.items():
        assert cells[("ours", task, algo)][1] == subdir
    store = REPO_ROOT / "results" / "runs"
    for task, algo in (("ood", "bc"), ("ood", "iql"), ("quarter", "iql")):
        subdir = cells[("ours", task, algo)][1]
        assert all((store / f"{subdir}_seed{s}" / "results.json").exists() for s in ctx.seeds)
    cell = cells[("d3rlpy", "ood", "td3_bc")][0]
    assert RUNNERS["d3rlpy"].subdir(ctx, cell) == cells[("d3rlpy", "ood", "td3_bc")][1]


def test_td3_bc_settings_reach_both_sides(on_quality):
    """TD3+BC: standardised observations on both sides (BC and IQL keep ``observation``),
    the worker's d3rlpy config the paper's defaults at the cross-check's lr and batch."""
    from hydra import compose, initialize_config_dir

    from disa_iql.study.runner import CONFIG_DIR
    from disa_iql.study.specs.crosscheck import worker_command

    ctx, cells = on_quality
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        for algo, want in (("td3_bc", "standardize"), ("bc", "raw")):
            cell = cells[("ours", "ood", algo)][0]
            cfg = compose("train", overrides=[*cell.overrides(ctx), "seed=0"])
            assert cfg.preprocess.observation.value == want
            assert cfg.task.dataset.endswith("/ood-medium-replay")
    out = Path("runs/x")
    cmd = worker_command(
        ctx.options, cells[("d3rlpy", "ood", "td3_bc")][0], 2, Path("data/ood-medium-replay"), out
    )
    assert cmd[:2] == [ctx.options.python, str(BENCHMARKS / "d3rlpy_worker.py")]
    args = worker.parse_args(cmd[2:])
    assert (args.algo, args.seed, args.steps, args.observation) == (
        "td3_bc",
        2,
        20000,
        "standardize",
    )
    assert args.dataset == Path("data/ood-medium-replay") and args.out == out
    assert worker.hyperparameters(args) == {
        "actor_learning_rate": 3e-4,
        "critic_learning_rate": 3e-4,
        "batch_size": 256,
        "gamma": 0.99,
        "tau": 0.005,
        "n_critics": 2,
        "alpha": 2.5,
        "target_smoothing_sigma": 0.2,
        "target_smoothing_clip": 0.5,
        "update_actor_interval": 2,
    }
    bc = worker.parse_args(
        worker_command(ctx.options, cells[("d3rlpy", "ood", "bc")][0], 0, Path("d"), out)[2:]
    )
    assert bc.observation == "raw" and worker.ENCODERS["td3_bc"] == (
        "actor_encoder_factory",
        "critic_encoder_factory",
    )


def test_unknown_algorithm_or_quality_is_a_one_line_error():
    from disa_iql.study.launch import StudyError
    from disa_iql.study.specs.crosscheck import Crosscheck

    with pytest.raises(StudyError, match=r"study.quality='replay' .* 'medium-replay'"):
        Crosscheck().arms(_context(quality="replay"))
    with pytest.raises(StudyError, match=r"\['disa_iql'\] not cross-checked; choose from"):
        Crosscheck().arms(_context(algos="[bc,disa_iql]"))


@pytest.mark.slow  # a d3rlpy process: its imports alone take seconds
@pytest.mark.skipif(not D3RLPY_PYTHON.exists(), reason="no .venv-crosscheck (make crosscheck)")
def test_the_worker_trains_td3_bc_with_d3rlpy(tiny_dataset, tmp_path):
    """20 real d3rlpy TD3+BC steps on the tiny dataset: the paper's settings in its config,
    the exported policy (scaler inside) our evaluator's policy in env units."""
    from disa_iql.study.specs.crosscheck import TorchScriptPolicy

    out = tmp_path / "run"
    cmd = [str(D3RLPY_PYTHON), str(BENCHMARKS / "d3rlpy_worker.py"), "--dataset"]
    cmd += [str(tiny_dataset), "--algo", "td3_bc", "--steps", "20", "--batch-size", "32"]
    cmd += ["--observation", "standardize", "--out", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    result = json.loads((out / "result.json").read_text())
    config = result["d3rlpy_config"]
    assert result["algo"] == "td3_bc" and result["steps"] == 20 and config["batch_size"] == 32
    assert (config["alpha"], config["update_actor_interval"]) == (2.5, 2)
    assert (config["target_smoothing_sigma"], config["target_smoothing_clip"]) == (0.2, 0.5)
    assert config["observation_scaler"]["type"] == "standard"
    metadata, _ = worker.read_dataset(tiny_dataset)
    norm = metadata["normalization"]
    policy = TorchScriptPolicy(out / "policy.pt", norm["action_low"], norm["action_high"])
    obs = torch.randn(4, len(norm["obs_mean"]))
    action = policy(TensorDict({"observation": obs}, batch_size=[4]))["action"]
    low, high = torch.tensor(norm["action_low"]), torch.tensor(norm["action_high"])
    assert action.shape == (4, len(low)) and ((action >= low) & (action <= high)).all()


def _cell(arm, task, algo, success, unseen=None, rate=50.0):
    from disa_iql.study.records import CellRuns, Run

    runs = []
    for seed, s in enumerate(success):
        metrics = {"success_rate": s, "average_return": 10.0 * s, "average_steps": 100.0 - s}
        if unseen is not None:
            metrics |= {"unseen_success_rate": unseen[seed], "seen_success_rate": 1.0}
        runs.append(
            Run(
                seed,
                Path(arm, task, algo, str(seed)),
                metrics,
                [],
                400.0,
                {"d3rlpy_version": "2.8.1"},
                steps=int(rate * 400),
            )
        )
    return CellRuns(arm, task, algo, runs)


def test_report_tables_and_verdicts(tmp_path):
    from disa_iql.study.results import Results
    from disa_iql.study.specs.crosscheck import Crosscheck

    found = [
        _cell("ours", "in_dist", "bc", [0.9, 0.7, 0.8]),
        _cell("d3rlpy", "in_dist", "bc", [0.8, 0.8, 0.8]),
        _cell("ours", "ood", "iql", [0.6, 0.7, 0.8], [0.4, 0.5, 0.6]),
        _cell("d3rlpy", "ood", "iql", [0.9, 0.9, 0.9], [0.7, 0.7, 0.7], rate=25.0),
    ]
    ctx = _context()
    r = Results(ctx, {(c.arm, c.task, c.algo): c for c in found}, 2000, tmp_path)
    lines = Crosscheck().report(r)

    def row(start: str) -> list[str]:  # the cells of the first table's row, its data column out
        cells = [c.strip() for c in next(ln for ln in lines if ln.startswith(start)).split("|")]
        assert cells[2] == "expert"
        return [cells[1], *cells[3:-1]]

    bc = row("| in_dist | expert | bc | 3 / 3 |")
    assert bc[3].startswith("80.0 [") and bc[4] == "80.0 [80.0, 80.0]"
    assert bc[5:9] == ["-"] * 4 and bc[10] == "-"  # in_dist: no halves
    assert bc[9].startswith("+0.0 [") and bc[11] == "CI includes 0: not resolved"
    iql = row("| ood | expert | iql |")
    assert iql[3].startswith("70.0 [") and iql[5].startswith("50.0 [")  # ours, unseen half
    assert iql[6] == "70.0 [70.0, 70.0]" and iql[8] == "100.0 [100.0, 100.0]"
    assert iql[9].startswith("-20.0 [-30.0, ") and iql[11] == "CI excludes 0"
    assert "| in_dist | expert | bc | 8.00 | 8.00 | 99.2 | 99.2 | 50.0 | 50.0 |" in lines
    assert any(
        ln.startswith("| ood | expert | iql |") and ln.endswith("| 50.0 | 25.0 |") for ln in lines
    )
    text = "\n".join(lines)
    assert "- d3rlpy 2.8.1; preprocessing (both): observation `raw`, reward" in text
    assert "- data (both): quality `expert`, `data/default/<task>`" in text


def test_report_names_the_data_and_td3_bcs_observations(tmp_path):
    from disa_iql.study.results import Results
    from disa_iql.study.specs.crosscheck import Crosscheck

    found = [
        _cell(arm, task, "td3_bc", [0.5, 0.6], [0.2, 0.3])
        for arm in ("ours", "d3rlpy")
        for task in ("ood", "quarter")
    ]
    ctx = _context("crosscheck_quality")
    r = Results(ctx, {(c.arm, c.task, c.algo): c for c in found}, 200, tmp_path)
    lines = Crosscheck().report(r)
    text = "\n".join(lines)
    assert "observation `raw` (td3_bc `standardize`), reward `scale`" in text
    assert "- data (both): quality `medium-replay`, `data/default/<task>-medium-replay`" in text
    for task in ("ood", "quarter"):  # both leave goals unseen: their halves are shown
        row = next(ln for ln in lines if ln.startswith(f"| {task} | medium-replay | td3_bc | 2 /"))
        assert "| 25.0 [20.0, 30.0] | 25.0 [20.0, 30.0] | 100.0 [100.0, 100.0] |" in row


def test_torchscript_policy_writes_env_actions(tmp_path):
    from disa_iql.study.specs.crosscheck import TorchScriptPolicy

    net = torch.nn.Sequential(torch.nn.Linear(11, 5), torch.nn.Tanh())
    path = tmp_path / "policy.pt"
    torch.jit.trace(net, torch.zeros(1, 11)).save(str(path))
    low, high = [0.0, 0.0, 0.0, 0.0, -1.0], [1.0, 1.0, 1.0, 1.0, 1.0]
    policy = TorchScriptPolicy(path, low, high)
    obs = torch.randn(7, 11)
    td = policy(TensorDict({"observation": obs}, batch_size=[7]))
    with torch.no_grad():
        unit = net(obs)
    torch.testing.assert_close(td["action"][:, :4], (unit[:, :4] + 1) / 2)
    torch.testing.assert_close(td["action"][:, 4], unit[:, 4])
