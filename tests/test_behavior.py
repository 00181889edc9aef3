"""Behaviour policy: back-stepping transitions, reversibility, SAC+BER loop, checkpoints."""

from __future__ import annotations

import json
import math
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
from disa_iql.behavior.sac import _buffer, ber_share, sample_batch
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
    fwd, bwd = _buffer(100), _buffer(100)
    fwd.extend(TensorDict({"src": torch.zeros(50, 1)}, [50]))
    bwd.extend(TensorDict({"src": torch.ones(50, 1)}, [50]))
    batch = sample_batch(fwd, bwd, 40, 0.25)
    assert batch.shape == (40,) and batch["src"].sum().item() == 10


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
