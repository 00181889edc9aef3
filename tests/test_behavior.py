"""Behaviour policy: back-stepping transitions, reversibility, SAC+BER loop, checkpoints."""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
import torch
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli
from tensordict import TensorDict

from disa_iql.behavior.backstep import ForwardEpisode, backstep_transitions, reversal_error
from disa_iql.behavior.checkpoint import load_behavior_policy, save_policy
from disa_iql.behavior.config import BehaviorConfig
from disa_iql.behavior.episodes import EpisodeRecorder
from disa_iql.behavior.sac import TRANSITION_KEYS, _buffer, ber_share, sample_batch
from disa_iql.errors import CheckpointError
from disa_iql.networks import NetworkConfig, make_actor
from envs import SoftSnakeEnv, goal_reward
from envs.physics import Actuation, SnakeState


def record_episode(actions: torch.Tensor, goal=(5.0, 5.0)) -> tuple[ForwardEpisode, SoftSnakeEnv]:
    """Run paper-mode ``actions`` [T, 5] in one float64 env through the EpisodeRecorder."""
    env = SoftSnakeEnv(1, dtype=torch.float64)
    td = env.reset(TensorDict({"goal": torch.tensor([goal], dtype=torch.float64)}, [1]))
    rec = EpisodeRecorder(1, len(actions), dtype=torch.float64)
    rec.start(td)
    for a in actions:
        td["action"] = a[None].double()
        nxt = env.step(td)["next"]
        assert not rec.record(td["action"], nxt), "the goal is out of reach"
        td = nxt
    return rec.episode(0), env


def smooth_actions(steps: int = 30, flip: bool = True) -> torch.Tensor:
    """A slowly varying steering command, with one change of wave direction if ``flip``."""
    t = torch.arange(steps, dtype=torch.float64)
    steer = 0.8 * torch.sin(t / 6)
    c = torch.where((t < steps // 2) | (not flip), 1.0, -1.0)
    zero = torch.zeros_like(t)
    return torch.stack((zero, steer.clamp_min(0), zero, (-steer).clamp_min(0), c), -1)


def test_replaying_reversed_actions_returns_close_to_the_start():
    """Replay the reversed actions open loop from s_T: the body comes back to s_1.

    (The first step starts from rest and is not reversible; see the K-filter tests.)
    """
    ep, env = record_episode(smooth_actions(30, flip=False))
    dyn = env.dynamics
    s = SnakeState(ep.com[-1:], ep.heading[-1:], -ep.com_vel[-1:], -ep.heading_rate[-1:])
    b = torch.cat((torch.zeros(1, 4, dtype=torch.float64), ep.bias))  # b_{-1} .. b_{T-1}
    far = torch.full((1, 2), 1e3, dtype=torch.float64)
    active = torch.ones(1, dtype=torch.bool)
    for k in reversed(range(1, ep.n_steps)):
        act = Actuation(8 * b[k : k + 1], 8 * b[k + 1 : k + 2], -ep.direction[k : k + 1])
        s, _, _, _ = dyn.step(s, act, far, active)
    path = (ep.com[2:] - ep.com[1:-1]).norm(dim=-1).sum().item()
    miss = (s.com[0] - ep.com[1]).norm().item()
    assert path > 0.5
    assert miss < 0.06 * path, f"returned within {miss:.4f} m after a {path:.3f} m path"
    assert abs(s.heading[0].item() - ep.heading[1].item()) < 0.02


def test_reversal_error_is_small_except_from_rest_and_at_a_direction_change():
    ep, env = record_episode(smooth_actions(30))
    error, step = reversal_error(ep, env.dynamics)
    ratio = error / step
    flip = 15  # the step where c changes sign
    steady = torch.cat((ratio[1:flip], ratio[flip + 1 :]))
    assert steady.max() < 0.1, "a steady gait reverses within 10 % of its step"
    assert ratio[0] > 0.5 and ratio[flip] > 0.9, "start from rest and direction flips do not"


def test_backstep_transitions_satisfy_reward_function_and_k_filter():
    ep, env = record_episode(smooth_actions(30))
    k = 0.3
    back, ratio = backstep_transitions(ep, env.dynamics, k_filter=k)
    keep = ratio <= k
    assert 0 < back.shape[0] == int(keep.sum()) < ep.n_steps, "some but not all steps kept"
    error, step = reversal_error(ep, env.dynamics)
    torch.testing.assert_close(ratio, error / step)
    idx = keep.nonzero().flatten()
    # the relabelled goal is X_0: observations hold X_0 - X and the env's bearing error
    torch.testing.assert_close(back["next", "observation"][:, :2], ep.com[0] - ep.com[idx])
    torch.testing.assert_close(back["observation"][:, :2], ep.com[0] - ep.com[idx + 1])
    # reward recomputed with the env's reward function from the next observation
    nobs = back["next", "observation"]
    dist = nobs[:, :2].norm(dim=-1)
    dist0 = (ep.com[0] - ep.com[-1]).norm()
    success = dist <= env.params.goal_tolerance
    expected = goal_reward(dist, dist0.expand_as(dist), nobs[:, 2], success)
    torch.testing.assert_close(back["next", "reward"][:, 0], expected)
    assert torch.equal(back["next", "terminated"][:, 0], success)
    assert torch.equal(back["next", "done"][:, 0], success)
    # the reversed action: previous biases, opposite wave direction
    torch.testing.assert_close(back["action"][:, 4], -ep.direction[idx])
    b_prev = torch.cat((torch.zeros(1, 4, dtype=torch.float64), ep.bias[:-1]))
    torch.testing.assert_close(back["action"][:, :4], b_prev[idx])
    # observation bias slots: (current, previous) = (b_k, b_{k+1}) -> next (b_{k-1}, b_k)
    torch.testing.assert_close(back["observation"][:, 3:7], ep.bias[idx])
    torch.testing.assert_close(back["next", "observation"][:, 7:11], ep.bias[idx])


def test_backstep_last_reversed_step_reaches_the_relabelled_goal():
    ep, env = record_episode(torch.tensor([[0, 0, 0, 0, 1.0]]).repeat(12, 1))
    back, ratio = backstep_transitions(ep, env.dynamics, k_filter=0.9)
    assert ratio[0] <= 0.9, "the first step (from rest) is kept with a loose filter"
    first = back[0]
    assert first["next", "success"].item() and first["next", "reward"].item() > 49.0
    near_start = (ep.com[:-1] - ep.com[0]).norm(dim=-1) <= 0.03  # X_0 and X_1 (0.027 m)
    assert torch.equal(back["next", "success"][:, 0], near_start[ratio <= 0.9])
    assert near_start.sum() == 2


def test_k_filter_must_be_below_one():
    ep, env = record_episode(smooth_actions(5))
    with pytest.raises(ValueError, match="k_filter"):
        backstep_transitions(ep, env.dynamics, k_filter=1.5)


def test_ber_share_decays_linearly_and_batches_mix_buffers():
    cfg = BehaviorConfig()
    cfg.ber.share_start, cfg.ber.decay_env_steps = 0.5, 1000
    assert ber_share(cfg, 0) == 0.5
    assert ber_share(cfg, 500) == pytest.approx(0.25)
    assert ber_share(cfg, 2000) == 0.0
    cfg.ber.enabled = False
    assert ber_share(cfg, 0) == 0.0

    def rows(source: float) -> TensorDict:  # SAC's keys, ``observation`` marking the buffer
        td = TensorDict({key: torch.zeros(50, 1) for key in TRANSITION_KEYS}, [50])
        td["observation"] = torch.full((50, 1), source)
        return td

    fwd, bwd = _buffer(100), _buffer(100)
    forward_rows = rows(0.0)
    forward_rows["goal"] = torch.zeros(50, 2)  # kept for the replay export, never sampled
    fwd.extend(forward_rows)
    bwd.extend(rows(1.0))
    batch = sample_batch(fwd, bwd, 40, 0.25)
    assert batch.shape == (40,) and batch["observation"].sum().item() == 10
    assert set(batch.keys(True, True)) == set(TRANSITION_KEYS)


def test_checkpoint_round_trip_without_pickle(tmp_path):
    actor = make_actor(11, 5, NetworkConfig(hidden_sizes=(16, 16)))
    meta = {
        "obs_dim": 11,
        "act_dim": 5,
        "hidden_sizes": [16, 16],
        "scale_lb": 0.1,
        "env": {"action_mode": "paper"},
    }
    save_policy(tmp_path, actor, meta)
    state = torch.load(tmp_path / "policy.pt", weights_only=True)  # tensors only
    assert all(isinstance(v, torch.Tensor) for v in state.values())
    policy, loaded_meta = load_behavior_policy(tmp_path)
    env = SoftSnakeEnv(8, seed=0)
    td = env.reset()
    action = policy(td.clone())["action"]
    assert action.shape == (8, 5)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    assert ((action >= low) & (action <= high)).all()
    torch.testing.assert_close(policy(td.clone())["action"], action)  # deterministic
    meta_path = tmp_path / "policy.json"
    save_policy(tmp_path / "other", make_actor(11, 5, NetworkConfig(hidden_sizes=(16, 16))), meta)
    (tmp_path / "other" / "policy.json").replace(meta_path)  # weights and JSON of two saves
    with pytest.raises(ValueError, match="does not match the weights_sha256"):
        load_behavior_policy(tmp_path)
    meta_path.write_text(json.dumps({**loaded_meta, "format": "something-else"}))
    with pytest.raises(ValueError, match="format"):
        load_behavior_policy(tmp_path)
    with pytest.raises(CheckpointError, match="make behavior"):
        load_behavior_policy(tmp_path / "missing")


#: tiny settings shared by the CLI tests (overridden per test)
TINY_BEHAVIOR = {
    "logger.wandb": "disabled",
    "behavior.n_envs": 16,
    "behavior.hidden_sizes": "[32,32]",
    "behavior.batch_size": 64,
}


def behavior_args(run, **overrides) -> list[str]:
    """The arguments of ``python -m disa_iql.behavior`` with the tiny settings, ``overrides``
    as key=value."""
    settings = {**TINY_BEHAVIOR, **{k.replace("__", "."): v for k, v in overrides.items()}}
    return [f"hydra.run.dir={run}", *(f"{key}={value}" for key, value in settings.items())]


def behavior_command(run, **overrides) -> list[str]:
    """``python -m disa_iql.behavior`` with the tiny settings, ``overrides`` as key=value."""
    return [sys.executable, "-m", "disa_iql.behavior", *behavior_args(run, **overrides)]


# SUBPROCESS (slow): the same command in a new process; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_behavior_cli_smoke(tmp_path, capsys, in_process):
    """The Hydra entry point trains a tiny SAC+BER policy and writes its run directory."""
    run = tmp_path / "run"
    args = behavior_args(
        run,
        behavior__total_env_steps=480,  # 30 iterations of 16 envs, evaluated twice: each
        behavior__warmup_env_steps=160,  # evaluation is 150 env steps, most of the time
        behavior__updates_per_iteration=2,
        behavior__eval_every_env_steps=240,
        behavior__eval_goals=16,
        export_dir=tmp_path / "export",
    )
    result = run_cli(in_process, "disa_iql.behavior", args, capsys)
    assert result.code == 0, result.err[-2000:]
    assert "best success rate" in result.out
    for name in (
        "config.json",
        "code_version.json",
        "summary.json",
        "metrics.csv",
        "best/policy.pt",
        "last/policy.json",
    ):
        assert (run / name).exists(), name
    assert (tmp_path / "export" / "policy.pt").exists()
    rows = json.loads((run / "metrics.json").read_text())
    assert len(rows) == 2 and rows[-1]["env_steps"] == 480
    assert math.isfinite(rows[-1]["success_rate"])


@pytest.mark.slow  # a real Ctrl-C; test_behavior_cli_smoke is the fast CLI check
def test_behavior_cli_ctrl_c_stops_cleanly(tmp_path):
    """SIGINT after the first evaluation: exit 0, summary written, checkpoints loadable."""
    run = tmp_path / "run"
    cmd = behavior_command(
        run,
        behavior__total_env_steps=10_000_000,
        behavior__warmup_env_steps=160,
        behavior__updates_per_iteration=1,
        behavior__eval_every_env_steps=320,
        behavior__eval_goals=8,
        behavior__hidden_sizes="[16,16]",
        behavior__batch_size=32,
    )
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (run / "last" / "policy.json").exists():
            assert proc.poll() is None and time.monotonic() < deadline, "no evaluation happened"
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:  # a failed check leaves no trainer running
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert "interrupted" in out
    assert json.loads((run / "summary.json").read_text())["interrupted"] is True
    load_behavior_policy(run / "best")


# SUBPROCESS (slow): the same command in a new process; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_behavior_config_typo_is_rejected(tmp_path, capsys, in_process):
    args = [f"hydra.run.dir={tmp_path}", "behavior.n_env=3"]
    result = run_cli(in_process, "disa_iql.behavior", args, capsys)
    assert result.code != 0
    assert "n_env" in result.err


# ---------------------------------------------------------------- resuming (run_dir/state/)

#: a tiny run: 8 envs, an evaluation every 6 iterations (48 env steps), 1 update an iteration
#: from env step 24; with :func:`short_episodes`, 4-step episodes (done rows and BER data)
RESUME_RUN = {
    "n_envs": 8,
    "total_env_steps": 96,
    "warmup_env_steps": 24,
    "eval_every_env_steps": 48,
    "eval_goals": 5,
    "batch_size": 32,
    "buffer_size": 1000,
    "hidden_sizes": [16, 16],
    "updates_per_iteration": 1,
}
#: the same run as command-line overrides (the BER filter loosened for 4-step episodes)
RESUME_ARGS = [
    "logger.wandb=disabled",
    *(f"behavior.{k}={v}".replace(" ", "") for k, v in RESUME_RUN.items()),
    "behavior.ber.min_start_distance=0.0",
    "behavior.ber.k_filter=0.9",
]


def resume_config(**changes) -> BehaviorConfig:
    cfg = BehaviorConfig(**{**RESUME_RUN, **changes})
    cfg.ber.min_start_distance, cfg.ber.k_filter = 0.0, 0.9
    return cfg


def short_episodes(mp: pytest.MonkeyPatch) -> None:
    """Training and evaluation episodes of 4 steps (an evaluation costs 4 env steps, not 150)."""
    from disa_iql.behavior import sac
    from disa_iql.evaluate import evaluate_policy
    from envs.factory import make_env

    mp.setattr(sac, "make_env", lambda settings, n, **kw: make_env(settings, n, **kw, max_steps=4))
    mp.setattr(
        sac, "evaluate_policy", lambda p, n_goals: evaluate_policy(p, n_goals=n_goals, max_steps=4)
    )


class Killed(Exception):
    """Stands for a SIGKILL of the run (raised where the run would die)."""


def assert_same(a, b, where="") -> None:
    """``a`` and ``b`` (nested dicts / lists of tensors and plain values) are equal."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    """A run killed at its second evaluation (env step 96) after metrics.csv and the policy
    checkpoints, before its training state: ``state/`` is that of env step 48. Returns the run
    directory and what the first save held in memory (tensors, info, buffer rows and writers)."""
    from disa_iql.behavior import state as state_io
    from disa_iql.behavior.sac import train_behavior

    run = tmp_path_factory.mktemp("behavior") / "run"
    saved, save_state = {}, state_io.save_state

    def save_once(run_dir, tensors, buffers, info):
        if saved:
            raise Killed
        saved.update(
            tensors=copy.deepcopy(tensors),
            info=copy.deepcopy(info),
            buffers={
                name: (state_io.buffer_rows(b).clone(), b.writer.state_dict())
                for name, b in buffers.items()
            },
        )
        return save_state(run_dir, tensors, buffers, info)

    with pytest.MonkeyPatch.context() as mp:
        short_episodes(mp)
        mp.setattr(state_io, "save_state", save_once)
        with pytest.raises(Killed):
            train_behavior(resume_config(), run, seed=0)
    return run, saved


def copied_run(killed_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(killed_run[0], run)
    return run


def test_behavior_state_holds_what_the_run_had_at_the_evaluation(killed_run):
    """Loaded into a fresh agent, the state gives back the loss module (actor, critics, target
    critics, log_alpha), the Adam state, both buffers row for row and the RNG states."""
    from disa_iql.behavior import sac
    from disa_iql.behavior import state as state_io
    from envs.factory import make_env

    run, saved = killed_run
    assert [r["env_steps"] for r in json.loads((run / "metrics.json").read_text())] == [48, 96]
    state, path = state_io.load_state(run)
    assert path == run / "state" and not list(run.glob("state.*"))
    # iterations end at env steps 8, 16, ..., 48; one update each from env step 24
    assert (state["env_steps"], state["grad_steps"], state["next_eval"]) == (48, 4, 96)
    assert [r["env_steps"] for r in state["metrics"]] == [48]
    cfg = resume_config()
    agent = sac.make_sac_agent(cfg, 11, 5)
    forward, backward = sac._buffer(cfg.buffer_size), sac._buffer(cfg.buffer_size)
    env = make_env({"action_mode": "paper"}, cfg.n_envs, seed=1)
    sac.restore_state(state, agent, forward, backward, env)
    assert_same(agent.loss.state_dict(), saved["tensors"]["loss"], "loss")
    assert_same(agent.optimizer.state_dict(), saved["tensors"]["optimizer"], "optimizer")
    actor = saved["tensors"]["loss"]
    for key, value in agent.actor.state_dict().items():  # the policy is the loss's actor
        assert torch.equal(value, actor[f"actor_network_params.{key}"]), key
    assert torch.equal(torch.get_rng_state(), saved["tensors"]["rng"]["torch"])
    assert torch.equal(env._rng.get_state(), saved["tensors"]["rng"]["env"])
    for name, buffer in (("forward", forward), ("backward", backward)):
        rows, writer = saved["buffers"][name]
        assert len(buffer) == len(rows) and buffer.writer.state_dict() == writer
        assert (state_io.buffer_rows(buffer) == rows).all(), name
    assert len(forward) == 48 and len(backward) > 0
    assert {k: state[k] for k in saved["info"]} == saved["info"]


def test_behavior_resumes_a_killed_run(killed_run, tmp_path, monkeypatch, capsys):
    """Resumed with a larger total_env_steps: the counters go on from the state, metrics.csv
    has each evaluation once, episode ids go on increasing and the episodes cut by the
    resume are not in the replay export."""
    from disa_iql.behavior import state as state_io
    from disa_iql.behavior.replay import complete_episodes
    from disa_iql.behavior.sac import train_behavior

    run, saved = copied_run(killed_run, tmp_path), killed_run[1]
    short_episodes(monkeypatch)
    summary = train_behavior(resume_config(total_env_steps=128), run, seed=0)
    out, err = capsys.readouterr()
    assert "resuming from" in out and "48/128" in err  # the progress bar starts at 48
    assert summary["resumed_from_env_steps"] == 48
    assert (summary["env_steps"], summary["grad_steps"]) == (128, 4 + 10)
    rows = json.loads((run / "metrics.json").read_text())
    assert [(r["env_steps"], r["grad_steps"]) for r in rows] == [(48, 4), (96, 10), (128, 14)]
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3
    state, _ = state_io.load_state(run)
    assert (state["env_steps"], state["grad_steps"], state["next_eval"]) == (128, 14, 144)
    forward = state["rows"]["forward"]
    episode, done = forward["episode"], forward["next", "done"][:, 0]
    assert torch.equal(forward[:48]["episode"], saved["buffers"]["forward"][0]["episode"])
    cut = saved["tensors"]["slot_episode"]  # running at the state: ended by the resume
    assert forward[48:]["episode"].min() > cut.max(), "ids after the resume are new ones"
    ended = episode[done]
    assert torch.isin(episode, cut).any() and not torch.isin(cut, ended).any()
    replay = complete_episodes(forward)
    assert len(replay) == int(torch.isin(episode, ended).sum()) > 0
    assert replay["next", "done"][:, 0].sum() == len(torch.unique(ended))


def test_behavior_refuses_a_state_of_another_config(killed_run, tmp_path, monkeypatch, capsys):
    from disa_iql.behavior import state as state_io
    from disa_iql.behavior.sac import train_behavior
    from disa_iql.errors import ConfigError

    run = copied_run(killed_run, tmp_path)
    with pytest.raises(ConfigError) as error:
        train_behavior(resume_config(lr=1e-3, total_env_steps=500), run, seed=1)
    message = str(error.value)
    assert "\n" not in message and "total_env_steps" not in message
    assert "behavior.lr: 0.0003 -> 0.001, seed: 0 -> 1" in message
    assert "hydra.run.dir" in message and "resume=false" in message
    short_episodes(monkeypatch)  # resume=false: the state is replaced by the new run's
    cfg = resume_config(lr=1e-3, total_env_steps=8, warmup_env_steps=8, eval_every_env_steps=8)
    summary = train_behavior(cfg, run, seed=1, resume=False)
    assert "removed the training state" in capsys.readouterr().out
    assert summary["resumed_from_env_steps"] is None and summary["env_steps"] == 8
    state, _ = state_io.load_state(run)
    assert state["env_steps"] == 8 and state["config"]["behavior.lr"] == 1e-3
    assert [r["env_steps"] for r in json.loads((run / "metrics.json").read_text())] == [8]


def test_behavior_state_survives_torn_writes(killed_run, tmp_path, monkeypatch, capsys):
    """A save that fails or is killed midway, or between its two renames, leaves a state
    that loads: the previous one."""
    from disa_iql.behavior import sac
    from disa_iql.behavior import state as state_io
    from disa_iql.errors import CheckpointError

    run = copied_run(killed_run, tmp_path)
    buffer = sac._buffer(10)
    buffer.extend(TensorDict({"x": torch.ones(3, 1)}, [3]))

    def disk_full(directory):
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as mp:  # fails after training.pt and the buffers, before state.json
        mp.setattr(state_io, "_hashes", disk_full)
        with pytest.raises(OSError, match="No space"):
            state_io.save_state(run, {"x": torch.zeros(1)}, {"forward": buffer}, {"env_steps": 9})
    assert sorted(p.name for p in run.glob("state*")) == ["state"]
    assert state_io.load_state(run)[0]["env_steps"] == 48
    # killed while writing: a temporary without its state.json; a live writer's is kept
    proc = subprocess.Popen(["true"])
    proc.wait()  # its pid runs no more
    leftover = run / f"state.{proc.pid}-deadbeef.tmp"
    live = run / f"state.{os.getpid()}-0badf00d.tmp"
    for tmp in (leftover, live):
        shutil.copytree(run / "state", tmp)
        (tmp / "state.json").unlink()
    assert state_io.load_state(run)[0]["env_steps"] == 48
    assert state_io.remove_stale_temporaries(run) == [leftover] and live.exists()
    shutil.rmtree(live)
    # killed between the renames: state/ moved to state.previous/, the new one not yet in place
    (run / "state").rename(run / "state.previous")
    capsys.readouterr()
    state, path = state_io.load_state(run)
    assert path == run / "state.previous" and state["env_steps"] == 48
    assert "resuming from" in capsys.readouterr().err
    # a state/ missing a file falls back to state.previous/; both damaged: one line
    shutil.copytree(run / "state.previous", run / "state")
    (run / "state" / "forward" / "observation.memmap").unlink()
    assert state_io.load_state(run)[1] == run / "state.previous"
    assert "observation.memmap missing" in capsys.readouterr().err
    (run / "state.previous" / "training.pt").write_bytes(b"torn")
    with pytest.raises(CheckpointError) as error:
        state_io.load_state(run)
    assert "\n" not in str(error.value) and "resume=false" in str(error.value)


def test_behavior_cli_resumes_and_refuses_another_config(killed_run, tmp_path, capsys, monkeypatch):
    """The Hydra app: another config is refused in one line; the same one resumes and says
    so in its summary."""
    run = copied_run(killed_run, tmp_path)
    short_episodes(monkeypatch)
    args = [f"hydra.run.dir={run}", *RESUME_ARGS]
    result = run_cli(True, "disa_iql.behavior", [*args, "behavior.lr=0.001"], capsys)
    assert result.code == 2, result.err[-2000:]
    lines = [x for x in result.err.splitlines() if x.startswith("error:")]
    assert len(lines) == 1 and "behavior.lr: 0.0003 -> 0.001" in lines[0], result.err[-2000:]
    assert not (run / "config.json").exists(), "a refused command records no config"
    result = run_cli(True, "disa_iql.behavior", args, capsys)
    assert result.code == 0, result.err[-2000:]
    assert "resumed             from env step 48" in result.out
    assert json.loads((run / "summary.json").read_text())["resumed_from_env_steps"] == 48
    rows = json.loads((run / "metrics.json").read_text())
    assert [r["env_steps"] for r in rows] == [48, 96]
