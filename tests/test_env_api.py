"""TorchRL / gymnasium API of SoftSnakeEnv: specs, resets, seeding, bad input, termination."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from cli_helpers import IN_PROCESS, SUBPROCESS, run_cli
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from envs import GYM_ID, SoftSnakeEnv
from envs.controllers import ScriptedController
from envs.numpy_reference import NumpySnake
from envs.render import save_rollouts_png
from envs.rollout import run_episodes

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("mode, obs_dim, act_dim", [("paper", 11, 5), ("two_bias", 7, 3)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_check_env_specs(mode, obs_dim, act_dim, dtype, device):
    env = SoftSnakeEnv(4, action_mode=mode, dtype=dtype, device=device, seed=0)
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (4, obs_dim)
    assert env.action_spec.shape == (4, act_dim)
    td = env.rollout(5)
    assert td["next", "observation"].dtype == dtype
    assert td["next", "observation"].device.type == device
    for key, shape in [
        ("com", (4, 5, 2)),
        ("goal", (4, 5, 2)),
        ("heading", (4, 5)),
        ("success", (4, 5, 1)),
    ]:
        assert td["next", key].shape == shape, key


def test_reset_uses_given_goals():
    goals = torch.tensor([[0.5, 0.0], [-0.2, 0.3], [0.0, -0.7]])
    env = SoftSnakeEnv(3, seed=0)
    td = env.reset(TensorDict({"goal": goals}, batch_size=[3]))
    torch.testing.assert_close(td["goal"], goals)
    torch.testing.assert_close(td["observation"][:, :2], goals)  # COM starts at the origin
    td = env.rand_step(td)
    torch.testing.assert_close(td["next", "goal"], goals)


def test_partial_reset_only_touches_masked_envs():
    """Reset envs 0 and 2 mid-episode; envs 1 and 3 go on exactly as in an env never reset."""
    env, twin = SoftSnakeEnv(4, seed=0), SoftSnakeEnv(4, seed=0)
    td, td_twin = env.reset(), twin.reset()
    actions = torch.rand(6, 4, 5, generator=torch.Generator().manual_seed(0))
    for a in actions[:3]:
        td = env.step(td.set("action", a))["next"].clone()
        td_twin = twin.step(td_twin.set("action", a))["next"].clone()
    mask = torch.tensor([[True], [False], [True], [False]])
    keep = ~mask[:, 0]
    goal = td["goal"].clone()
    goal[~keep] = 0.4
    td = env.reset(td.set("_reset", mask).set("goal", goal))
    torch.testing.assert_close(td["com"][~keep], torch.zeros(2, 2))
    torch.testing.assert_close(td["goal"][~keep], torch.full((2, 2), 0.4))
    assert (td["step_count"][~keep] == 0).all() and (td["step_count"][keep] == 3).all()
    np.testing.assert_allclose(td["heading"][~keep].numpy(), 0.07, rtol=1e-6)
    torch.testing.assert_close(td["observation"][keep], td_twin["observation"][keep])
    for a in actions[3:]:
        td = env.step(td.set("action", a))["next"].clone()
        td_twin = twin.step(td_twin.set("action", a))["next"].clone()
    torch.testing.assert_close(td["com"][keep], td_twin["com"][keep], rtol=0, atol=0)
    assert not torch.equal(td["com"][~keep], td_twin["com"][~keep])


def test_same_seed_same_rollout_and_different_seed_different_goals():
    def run(seed: int) -> TensorDict:
        env = SoftSnakeEnv(6, seed=seed)
        env.set_seed(seed)
        torch.manual_seed(seed)  # rand actions come from the global generator
        return env.rollout(20, break_when_any_done=False)

    a, b, c = run(3), run(3), run(4)
    assert (a == b).all()
    assert not torch.equal(a["goal"], c["goal"])


@pytest.mark.parametrize(
    "region, check",
    [
        ("full", lambda g: True),
        ("left", lambda g: bool((g[:, 0] < 0).all())),
        ("right", lambda g: bool((g[:, 0] > 0).all())),
    ],
)
def test_goal_regions(region, check):
    env = SoftSnakeEnv(2000, goal_region=region, radius_range=(0.3, 0.8), seed=0)
    goals = env.reset()["goal"]
    radius = goals.norm(dim=-1)
    assert radius.min() >= 0.3 - 1e-6 and radius.max() <= 0.8 + 1e-6
    assert check(goals)
    if region == "full":
        angles = torch.atan2(goals[:, 1], goals[:, 0])
        assert (angles > 2.5).any() and (angles < -2.5).any() and (angles.abs() < 0.5).any()


def test_unknown_goal_region_and_action_mode():
    with pytest.raises(ValueError, match="valid: \\['full', 'left', 'quarter', 'right'\\]"):
        SoftSnakeEnv(1, goal_region="top")
    with pytest.raises(ValueError, match="unknown action_mode 'three_bias'"):
        SoftSnakeEnv(1, action_mode="three_bias")


@pytest.mark.parametrize(
    "bad, message",
    [
        (torch.tensor([[0.0, float("nan"), 0.0, 0.0, 1.0]]), "NaN or inf"),
        (torch.tensor([[0.0, 0.0, float("inf"), 0.0, 1.0]]), "NaN or inf"),
        (torch.zeros(1, 3), r"shape \[B, 5\]"),
    ],
)
def test_bad_actions_raise_clear_errors(bad, message):
    env = SoftSnakeEnv(1, seed=0)
    td = env.reset()
    td["action"] = bad
    with pytest.raises(ValueError, match=message):
        env.step(td)


def test_out_of_range_actions_are_clipped_to_the_spec():
    env_a, env_b = SoftSnakeEnv(1, seed=0), SoftSnakeEnv(1, seed=0)
    td_a, td_b = env_a.reset(), env_b.reset()
    td_a["action"] = torch.tensor([[2.0, -1.0, 0.5, 3.0, -7.0]])
    td_b["action"] = torch.tensor([[1.0, 0.0, 0.5, 1.0, -1.0]])
    out_a, out_b = env_a.step(td_a)["next"], env_b.step(td_b)["next"]
    assert (out_a == out_b).all()


def test_goal_reached_stops_mid_period():
    """A goal 0.05 m ahead is reached during the second step, which stops before 20 substeps."""
    goal = torch.tensor([[0.05 * math.cos(0.07), 0.05 * math.sin(0.07)]], dtype=torch.float64)
    env = SoftSnakeEnv(1, dtype=torch.float64)
    td = env.reset(TensorDict({"goal": goal}, batch_size=[1]))
    twin = NumpySnake()
    twin.reset(goal[0].numpy())
    for _ in range(5):
        td["action"] = torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)
        nxt = env.step(td)["next"]
        out = twin.step(np.zeros(4), 1.0)
        if nxt["done"].item():
            break
        td = nxt
    assert nxt["success"].item() and nxt["terminated"].item() and not nxt["truncated"].item()
    assert out["success"] and out["n_substeps"] < 20
    assert (nxt["goal"] - nxt["com"]).norm().item() <= 0.03
    np.testing.assert_allclose(nxt["com"][0].numpy(), twin.com, atol=1e-12)
    assert nxt["reward"].item() > 49.0


def test_time_limit_truncates():
    env = SoftSnakeEnv(2, max_steps=7, seed=0)
    env.reset(TensorDict({"goal": torch.full((2, 2), 5.0)}, batch_size=[2]))
    td = env.rollout(
        10,
        auto_reset=False,
        tensordict=env.reset(TensorDict({"goal": torch.full((2, 2), 5.0)}, batch_size=[2])),
    )
    assert td.shape == (2, 7)
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()
    assert not td["next", "done"][:, :-1].any()


def test_rollout_with_auto_reset_samples_new_goals():
    env = SoftSnakeEnv(3, max_steps=4, seed=0)
    td = env.rollout(9, break_when_any_done=False)
    goals = td["goal"]
    assert not torch.equal(goals[:, 0], goals[:, 5]), "a reset after the time limit draws new goals"
    assert (td["step_count"][:, 4] == 0).all()


def test_run_episodes_and_rendering(tmp_path):
    env = SoftSnakeEnv(6, seed=3)
    ep = run_episodes(env, ScriptedController(env))
    assert ep.com.shape[0] == 6 and ep.com.shape[2] == 2
    assert ((ep.steps >= 1) & (ep.steps <= 150)).all()
    assert (ep.steps[~ep.success] == 150).all()
    reached = (ep.goals - ep.com[torch.arange(6), ep.steps]).norm(dim=-1)
    assert (reached[ep.success] <= 0.03).all()
    png = save_rollouts_png(
        tmp_path / "t.png",
        list(ep.com.numpy()),
        ep.goals.numpy(),
        list(ep.body.numpy()),
        ep.success.tolist(),
    )
    assert png.stat().st_size > 10_000


@pytest.mark.filterwarnings("ignore:.*Box observation space")
def test_gymnasium_env_passes_checker():
    env = gym.make(GYM_ID, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=1, options={"goal": (0.0, 0.5)})
    assert obs.shape == (11,) and obs.dtype == np.float32
    np.testing.assert_allclose(info["goal"], [0.0, 0.5])
    obs, reward, terminated, truncated, info = env.step(np.array([0, 0, 0, 0, 1], dtype=np.float32))
    assert np.isfinite(reward) and not terminated and not truncated
    assert env.render().shape[-1] == 3


def test_gymnasium_matches_torchrl_physics():
    genv = gym.make(GYM_ID, action_mode="two_bias")
    genv.reset(seed=0, options={"goal": (0.2, 0.6)})
    tenv = SoftSnakeEnv(1, action_mode="two_bias", dtype=torch.float64)
    td = tenv.reset(
        TensorDict({"goal": torch.tensor([[0.2, 0.6]], dtype=torch.float64)}, batch_size=[1])
    )
    for a in np.random.default_rng(0).uniform(-1, 1, size=(10, 3)):
        _, reward, *_, info = genv.step(a.astype(np.float32))
        td["action"] = torch.tensor(a.astype(np.float32), dtype=torch.float64)[None]
        td = tenv.step(td)["next"]
        np.testing.assert_allclose(info["com"], td["com"][0].numpy(), atol=1e-12)
        assert reward == pytest.approx(td["reward"].item(), abs=1e-12)


# SUBPROCESS (slow): the same command in a new process; the in-process run is the fast check
@pytest.mark.parametrize("in_process", [IN_PROCESS, SUBPROCESS])
def test_demo_cli_writes_figure_and_summary(tmp_path, capsys, in_process):
    out = tmp_path / "demo"
    # one goal (the default seed's is reached in 11 steps): episodes of unreached goals run
    # 150 steps, and the checks below hold for any number of goals
    result = run_cli(in_process, "envs.demo", ["--n-goals", "1", "--out", str(out)], capsys)
    assert result.code == 0, result.err[-2000:]
    assert "success_rate" in result.out
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert (out / "summary.json").exists()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    actions = torch.rand(20, 8, 5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    outs = []
    for device in ("cpu", "cuda"):
        env = SoftSnakeEnv(8, dtype=torch.float64, device=device, seed=5)
        td = env.reset()
        for a in actions:
            td["action"] = a.to(device)
            td = env.step(td)["next"]
        outs.append(td["com"].cpu())
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=1e-9)


def test_unseeded_env_leaves_the_global_rng_alone():
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    SoftSnakeEnv(4).reset()
    torch.testing.assert_close(torch.rand(3), expected)
