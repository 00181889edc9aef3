"""Physical behaviour of the simulator in paper mode (docs/design.md section 2.8)."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict

from envs import SnakeParams, SoftSnakeEnv

FAR_GOAL = (10.0, 10.0)  # never reached: pure locomotion


def rollout(env: SoftSnakeEnv, actions: torch.Tensor, goal=FAR_GOAL) -> dict[str, torch.Tensor]:
    """Apply ``actions`` [T, B, A] from reset; return com [T+1, B, 2], heading [T+1, B], obs."""
    goals = torch.tensor(goal, dtype=env.float_dtype).expand(env.n_envs, 2)
    td = env.reset(TensorDict({"goal": goals}, batch_size=env.batch_size))
    com, heading, obs = [td["com"]], [td["heading"]], [td["observation"]]
    for a in actions:
        td["action"] = a.to(env.float_dtype)
        td = env.step(td)["next"]
        com.append(td["com"])
        heading.append(td["heading"])
        obs.append(td["observation"])
    return {"com": torch.stack(com), "heading": torch.stack(heading), "obs": torch.stack(obs)}


def paper_action(b=(0.0, 0.0, 0.0, 0.0), c=1.0, steps=40, batch=1) -> torch.Tensor:
    return torch.tensor([*b, c], dtype=torch.float64).expand(steps, batch, 5)


def per_step_displacement(com: torch.Tensor, skip: int = 5) -> torch.Tensor:
    """Mean displacement per step after a transient, m (signed along the initial heading)."""
    d = com[-1, 0] - com[skip, 0]
    steps = com.shape[0] - 1 - skip
    heading0 = torch.tensor(SnakeParams().initial_heading, dtype=com.dtype)
    direction = torch.stack((torch.cos(heading0), torch.sin(heading0)))
    return (d @ direction) / steps


@pytest.mark.parametrize("c, sign", [(1.0, 1.0), (-1.0, -1.0)])
def test_straight_gait_speed_and_direction(c, sign):
    env = SoftSnakeEnv(1, dtype=torch.float64)
    out = rollout(env, paper_action(c=c))
    speed = per_step_displacement(out["com"]).item()
    assert speed * sign > 0, "c = +1 moves forward, c = -1 backward"
    assert abs(speed) == pytest.approx(0.030, abs=0.003)


def test_forward_and_backward_at_the_same_speed():
    env = SoftSnakeEnv(2, dtype=torch.float64)
    actions = torch.cat((paper_action(c=1.0), paper_action(c=-1.0)), dim=1)
    out = rollout(env, actions)
    step = (out["com"][-1] - out["com"][5]).norm(dim=-1) / 35
    assert step[0].item() == pytest.approx(step[1].item(), rel=0.05)


@pytest.mark.parametrize("b2, b4, sign", [(1.0, 0.0, 1.0), (0.0, 1.0, -1.0)])
def test_steering_pair_turns_with_the_sign_of_the_bias(b2, b4, sign):
    env = SoftSnakeEnv(1, dtype=torch.float64)
    out = rollout(env, paper_action(b=(0.0, b2, 0.0, b4), steps=30))
    turn = (out["heading"][-1] - out["heading"][5]).item() / 25
    assert turn * sign > 0
    assert abs(turn) == pytest.approx(0.045, rel=0.15), "about 0.045 rad per step at full bias"


@pytest.mark.parametrize("b1, b3", [(1.0, 0.0), (0.0, 1.0)])
def test_s_shaped_pair_gives_no_net_turn(b1, b3):
    env = SoftSnakeEnv(1, dtype=torch.float64)
    steer = rollout(env, paper_action(b=(0.0, 1.0, 0.0, 0.0), steps=30))
    s_bias = rollout(env, paper_action(b=(b1, 0.0, b3, 0.0), steps=30))
    turn_s = abs((s_bias["heading"][-1] - s_bias["heading"][5]).item())
    turn_c = abs((steer["heading"][-1] - steer["heading"][5]).item())
    assert turn_s < 0.02 * turn_c, f"S-bias turned {turn_s:.4f} rad vs C-bias {turn_c:.4f}"


def test_paper_and_two_bias_modes_agree_for_equivalent_actions():
    gen = torch.Generator().manual_seed(0)
    a2 = 2 * torch.rand(40, 4, 3, generator=gen, dtype=torch.float64) - 1  # two_bias actions
    zero = torch.zeros_like(a2[..., 0])
    paper = torch.stack(
        (
            a2[..., 0].clamp_min(0),
            a2[..., 1].clamp_min(0),
            (-a2[..., 0]).clamp_min(0),
            (-a2[..., 1]).clamp_min(0),
            a2[..., 2],
        ),
        -1,
    )
    assert paper.shape[-1] == 5 and zero.shape == a2.shape[:-1]
    out_p = rollout(
        SoftSnakeEnv(4, action_mode="paper", dtype=torch.float64), paper, goal=(0.3, 0.4)
    )
    out_t = rollout(
        SoftSnakeEnv(4, action_mode="two_bias", dtype=torch.float64), a2, goal=(0.3, 0.4)
    )
    torch.testing.assert_close(out_p["com"], out_t["com"], rtol=0, atol=1e-12)
    torch.testing.assert_close(out_p["heading"], out_t["heading"], rtol=0, atol=1e-12)
    torch.testing.assert_close(out_p["obs"][..., :3], out_t["obs"][..., :3], rtol=0, atol=1e-12)


def test_batch_equals_single_envs():
    gen = torch.Generator().manual_seed(1)
    n = 5
    actions = torch.rand(30, n, 5, generator=gen, dtype=torch.float64) * 2 - 1
    actions[..., :4] = actions[..., :4].abs()
    goals = torch.tensor([[0.4, 0.1], [-0.3, 0.5], [0.0, -0.6], [0.7, 0.0], [-0.5, -0.5]])
    batched = SoftSnakeEnv(n, dtype=torch.float64)
    td = batched.reset(TensorDict({"goal": goals}, batch_size=[n]))
    coms = []
    for a in actions:
        td["action"] = a
        td = batched.step(td)["next"]
        coms.append(td["com"])
    coms = torch.stack(coms)
    for i in range(n):
        single = rollout(
            SoftSnakeEnv(1, dtype=torch.float64),
            actions[:, i : i + 1],
            goal=tuple(goals[i].tolist()),
        )
        torch.testing.assert_close(single["com"][1:, 0], coms[:, i], rtol=0, atol=1e-12)


def test_float32_stays_close_to_float64_over_60_steps():
    gen = torch.Generator().manual_seed(2)
    actions = torch.rand(60, 8, 5, generator=gen, dtype=torch.float64) * 2 - 1
    actions[..., :4] = actions[..., :4].abs()
    out64 = rollout(SoftSnakeEnv(8, dtype=torch.float64), actions)
    out32 = rollout(SoftSnakeEnv(8, dtype=torch.float32), actions)
    drift = (out32["com"].double() - out64["com"]).norm(dim=-1).max().item()
    assert drift < 1e-4, f"float32 COM drift {drift:.2e} m over 60 steps"


def test_time_step_convergence():
    """dt = 0.05 s and dt = 0.001 s give the same gait: speed within ~1 %, turn rate within 5 %.
    Two envs in one batch (a batch costs what one env does): straight (b2 = 0; speed within
    1 %) and turning (b2 = 1; speed within 1.5 %, turn rate within 5 %)."""
    fine = dataclasses.replace(SnakeParams(), n_substeps=1000)
    actions = torch.cat([paper_action(b=(0.0, b2, 0.0, 0.0), steps=12) for b2 in (0.0, 1.0)], 1)
    coarse = rollout(SoftSnakeEnv(2, dtype=torch.float64), actions)
    exact = rollout(SoftSnakeEnv(2, dtype=torch.float64, params=fine), actions)
    speed = (coarse["com"][-1] - coarse["com"][5]).norm(dim=-1) / 7
    speed_fine = (exact["com"][-1] - exact["com"][5]).norm(dim=-1) / 7
    for env, rtol in ((0, 0.01), (1, 0.015)):
        assert speed[env].item() == pytest.approx(speed_fine[env].item(), rel=rtol), env
    turn = coarse["heading"][-1, 1] - coarse["heading"][5, 1]
    turn_fine = exact["heading"][-1, 1] - exact["heading"][5, 1]
    assert turn.item() == pytest.approx(turn_fine.item(), rel=0.05)
