"""Faults of the env after done and on bad input (issue 13, item 8): probes and regressions."""

from __future__ import annotations

import hashlib
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs import GYM_ID, SoftSnakeEnv, sample_goals
from envs.controllers import ScriptedController
from envs.errors import EnvInputError
from envs.numpy_reference import NumpySnake

HEADING0 = 0.07  # initial heading, rad
FAR = (5.0, 5.0)  # never reached in a test: runs into the time limit


def ahead(radius: float) -> tuple[float, float]:
    """A goal ``radius`` m straight ahead of the start, m."""
    return radius * math.cos(HEADING0), radius * math.sin(HEADING0)


def reset(env: SoftSnakeEnv, *goals: tuple[float, float]) -> TensorDict:
    g = torch.tensor(goals, dtype=env.float_dtype)
    return env.reset(TensorDict({"goal": g}, batch_size=env.batch_size))


def forward(env: SoftSnakeEnv) -> torch.Tensor:
    """Straight forward gait for every env, [B, 5]."""
    return torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0], dtype=env.float_dtype).expand(env.n_envs, 5)


# ------------------------------------------------------------------ bad arguments
@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"max_steps": 2.5}, r"max_steps must be an int >= 1, got 2.5 \(float\)"),
        ({"max_steps": True}, r"max_steps must be an int >= 1, got True \(bool\)"),
        ({"max_steps": "3"}, r"max_steps must be an int >= 1, got '3' \(str\)"),
        ({"max_steps": 0}, r"max_steps must be an int >= 1, got 0"),
        ({"batch_size": 2.5}, r"batch_size must be an int >= 1, got 2.5 \(float\)"),
        ({"batch_size": 0}, r"batch_size must be an int >= 1, got 0"),
        ({"batch_size": [True]}, r"batch_size must be an int >= 1, got True \(bool\)"),
        ({"batch_size": (2, 3)}, r"1-element sequence \[B\], got \(2, 3\)"),
        ({"radius_range": (0.0, 0.8)}, r"radius_range low 0.0 m must exceed goal_tolerance"),
        ({"radius_range": (0.3, math.inf)}, r"radius_range must satisfy 0 <= low <= high < inf"),
    ],
)
def test_bad_constructor_arguments_raise_clear_errors(kwargs, fragment):
    kwargs = {"batch_size": 1} | kwargs
    with pytest.raises(EnvInputError, match=fragment):
        SoftSnakeEnv(**kwargs)
    assert issubclass(EnvInputError, ValueError)


@pytest.mark.parametrize("batch_size", [3, (3,), [3], torch.Size([3]), np.int64(3)])
def test_valid_batch_sizes(batch_size):
    assert SoftSnakeEnv(batch_size, max_steps=np.int64(4)).batch_size == torch.Size([3])


# ------------------------------------------------------------------ goals
@pytest.mark.parametrize(
    "goal, strict, fragment",
    [
        ((0.0, 0.0), False, r"goal \(0.0, 0.0\) m of env 1 .* within goal_tolerance 0.03 m"),
        ((0.02, 0.01), False, r"within goal_tolerance 0.03 m of the start"),
        (FAR, True, r"radius 7.071 m\) is outside the annulus radius_range=\(0.3, 0.8\)"),
        ((0.1, 0.0), True, r"outside the annulus .* strict_goals=False"),
    ],
)
def test_goals_out_of_range_are_refused(goal, strict, fragment):
    env = SoftSnakeEnv(2, seed=0, strict_goals=strict)
    with pytest.raises(EnvInputError, match=fragment):
        reset(env, (0.5, 0.0), goal)


def test_goals_accepted_by_default_and_strict_annulus_edges():
    reset(SoftSnakeEnv(2, seed=0), FAR, ahead(0.05))  # any goal beyond the tolerance
    strict = SoftSnakeEnv(2000, seed=0, strict_goals=True)
    goals = sample_goals(2000, generator=torch.Generator().manual_seed(0))  # float32
    torch.testing.assert_close(strict.reset(TensorDict({"goal": goals}, [2000]))["goal"], goals)
    edges = torch.tensor([[0.3, 0.0], [0.0, -0.8]])
    reset(SoftSnakeEnv(2, seed=0, strict_goals=True), *edges.tolist())


def test_partial_reset_checks_only_the_goals_of_the_envs_reset():
    env = SoftSnakeEnv(2, seed=0)
    td = env.reset()
    goal = torch.tensor([[0.5, 0.0], [0.0, 0.0]])  # env 1 is not reset: its entry is ignored
    out = env.reset(td.set("_reset", torch.tensor([[True], [False]])).set("goal", goal))
    assert out["goal"][0].tolist() == [0.5, 0.0]
    with pytest.raises(EnvInputError, match="of env 1"):
        env.reset(td.set("_reset", torch.tensor([[False], [True]])).set("goal", goal))


# ------------------------------------------------------------------ bad actions
@pytest.mark.parametrize(
    "action, td_batch, fragment",
    [
        (torch.zeros(5), [], r"batch_size \[1\] .* got \[\]; action must have shape \[B, 5\] "),
        (torch.zeros(1, 3), [1], r"shape \[B, 5\] = \[1, 5\] in 'paper' mode, got \(1, 3\)"),
        (torch.zeros(1, 5, 1), [1], r"shape \[B, 5\] = \[1, 5\] .* got \(1, 5, 1\)"),
        (torch.full((1, 5), 0.5 + 0.5j), [1], r"real floating tensor, got dtype torch.complex64"),
        (torch.tensor([[0, 0, 0, 0, 1]]), [1], r"real floating tensor, got dtype torch.int64"),
        (torch.ones(1, 5, dtype=torch.bool), [1], r"real floating tensor, got dtype torch.bool"),
    ],
)
def test_bad_actions_raise_value_errors(action, td_batch, fragment):
    env = SoftSnakeEnv(1, seed=0)
    env.reset()
    with pytest.raises(EnvInputError, match=fragment):
        env.step(TensorDict({"action": action}, batch_size=td_batch))


# ------------------------------------------------------------------ after done
@pytest.mark.parametrize(
    "goal, max_steps, done_at, terminated",
    [(FAR, 3, 3, False), (ahead(0.08), 150, 2, True), (ahead(0.04), 3, 1, True)],
)
def test_done_env_is_frozen(goal, max_steps, done_at, terminated):
    """Steps after done: same state and step_count, reward 0, done flags unchanged."""
    env = SoftSnakeEnv(1, max_steps=max_steps, seed=0)
    td = reset(env, goal)
    for t in range(1, done_at + 4):
        td = env.step(td.set("action", forward(env)))["next"].clone()
        body = env.body_points()
        if t < done_at:
            assert not td["done"].any()
        elif t == done_at:
            last, last_body = td, body
            assert td["done"].all() and td["terminated"].item() is terminated
            assert td["truncated"].item() is not terminated and td["reward"].item() != 0
        else:
            assert td["reward"].item() == 0.0
            assert td["step_count"].item() == done_at <= max_steps
            for key in ("done", "terminated", "truncated", "success", "observation", "com"):
                assert torch.equal(td[key], last[key]), key
            for key in ("heading", "com_vel", "heading_rate", "goal"):
                assert torch.equal(td[key], last[key]), key
            assert torch.equal(body, last_body)


def test_done_envs_restart_after_a_partial_reset():
    env = SoftSnakeEnv(2, max_steps=4, seed=0)
    td = reset(env, ahead(0.04), FAR)
    for _ in range(2):
        td = env.step(td.set("action", forward(env)))["next"].clone()
    assert td["done"][:, 0].tolist() == [True, False] and td["step_count"][:, 0].tolist() == [1, 2]
    mask = td["done"].clone()
    reset_td = env.reset(td.clone().set("_reset", mask))
    td = reset_td.where(mask[:, 0], td.select(*reset_td.keys()))
    assert td["step_count"][:, 0].tolist() == [0, 2] and not td["done"].any()
    td = env.step(td.set("action", forward(env)))["next"]
    assert td["step_count"][:, 0].tolist() == [1, 3] and (td["reward"] != 0).all()


def test_torchrl_partial_step_mask_freezes_the_masked_envs():
    env, twin = SoftSnakeEnv(2, seed=0), SoftSnakeEnv(2, seed=0)
    td, td_twin = reset(env, FAR, FAR), reset(twin, FAR, FAR)
    td.set("_step", torch.tensor([[True], [False]]))
    out = env.step(td.set("action", forward(env)))["next"]
    ref = twin.step(td_twin.set("action", forward(twin)))["next"]
    assert torch.equal(out["observation"][0], ref["observation"][0])
    assert torch.equal(out["observation"][1], td_twin["observation"][1])
    assert out["step_count"][:, 0].tolist() == [1, 0] and out["reward"][1].item() == 0.0
    rollout = SoftSnakeEnv(2, max_steps=5, seed=0)
    data = rollout.rollout(
        20,
        break_when_any_done=False,
        break_when_all_done=True,
        auto_reset=False,
        tensordict=reset(rollout, ahead(0.04), FAR),
    )
    assert data.shape == (2, 5) and data["next", "done"][:, -1].all()
    assert data["next", "step_count"].max().item() == 5


# ------------------------------------------------------------------ steps before done
def mixed_rollout(dtype: torch.dtype) -> list[tuple[torch.Tensor, TensorDict, torch.Tensor]]:
    """6 envs, max_steps 12, 16 steps: successes at different steps, truncations, steps after
    done. Per step: live mask [B] (not done before the step), the step's output, body."""
    radii = [0.05, 0.1, 0.15, 0.5, 0.7, 0.4]
    angles = [HEADING0, HEADING0 + 0.2, HEADING0 - 0.3, 1.0, 3.0, -2.0]
    goals = [(r * math.cos(a), r * math.sin(a)) for r, a in zip(radii, angles, strict=True)]
    env = SoftSnakeEnv(6, max_steps=12, dtype=dtype, seed=0)
    ctrl = ScriptedController(env)
    gen = torch.Generator().manual_seed(0)
    goal = torch.tensor(goals).to(dtype)  # float32 goals, as recorded
    td = env.reset(TensorDict({"goal": goal}, batch_size=[6]))
    done = torch.zeros(6, dtype=torch.bool)
    steps = []
    for _ in range(16):
        action = ctrl(td).get("action")
        noise = 0.2 * torch.randn(action.shape, generator=gen, dtype=torch.float64).to(dtype)
        td.set("action", action + noise)
        nxt = env.step(td)["next"].clone()
        steps.append((~done, nxt.set("action", td["action"].clone()), env.body_points()))
        done = done | nxt["done"][:, 0]
        td = nxt.exclude("action")
    return steps


def _cpu_vendor() -> str:
    """``vendor_id`` of /proc/cpuinfo (``GenuineIntel``, ``AuthenticAMD``); "" elsewhere."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((ln.split(":")[1].strip() for ln in f if ln.startswith("vendor_id")), "")
    except OSError:
        return ""


#: sha256 of the live rows of ``mixed_rollout`` with the env before issue 13 item 8 (the parent
#: of 1591e07), torch 2.13 AVX512 CPU kernels, per CPU vendor: the float64 kernels give other
#: bits on AMD than on Intel (float32 agrees). Intel: recorded 2026-12-15 (an AMX Xeon); AMD:
#: the old env run from a worktree of 1591e07^ on an AVX512 EPYC, 2026-12-19.
RECORDED = {
    "GenuineIntel": {
        torch.float64: "b4fcffaba6f1748f670df03c531881344167c8ba00f403abc72f127de06c8361",
        torch.float32: "0b5764893452d4687e494703353f3d5c1da4d4c0677c2cc2b8bab1c76f6bf888",
    },
    "AuthenticAMD": {
        torch.float64: "eb85f13da0cc5d96989241576b79e2674f914104bd97ba2d15dd6144850b633a",
        torch.float32: "0b5764893452d4687e494703353f3d5c1da4d4c0677c2cc2b8bab1c76f6bf888",
    },
}
HASHED = (
    "observation",
    "reward",
    "done",
    "terminated",
    "truncated",
    "success",
    "com",
    "heading",
    "com_vel",
    "heading_rate",
    "step_count",
)


@pytest.mark.skipif(
    torch.backends.cpu.get_cpu_capability() != "AVX512" or not torch.__version__.startswith("2.13"),
    reason="the recorded hashes are of torch 2.13 AVX512 CPU kernels",
)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_steps_before_done_are_bit_identical_to_the_recorded_env(dtype):
    if _cpu_vendor() not in RECORDED:
        pytest.skip(f"no hash recorded for a {_cpu_vendor() or 'unknown'} CPU")
    sha = hashlib.sha256()
    for live, nxt, body in mixed_rollout(dtype):
        for key in HASHED:
            sha.update(nxt[key][live].contiguous().numpy().tobytes())
        sha.update(body[live].contiguous().numpy().tobytes())
    assert sha.hexdigest() == RECORDED[_cpu_vendor()][dtype]


def test_mixed_batch_matches_numpy_twin_before_done_and_is_frozen_after():
    steps = mixed_rollout(torch.float64)
    first = steps[0][1]
    twins = [NumpySnake() for _ in range(6)]
    for twin, goal in zip(twins, first["goal"].numpy(), strict=True):
        twin.reset(goal)
    prev = None
    ends = [0] * 6
    for t, (live, nxt, _) in enumerate(steps):
        low, high = np.array([0, 0, 0, 0, -1.0]), np.ones(5)
        for i in range(6):
            if live[i]:
                a = np.clip(nxt["action"][i].numpy(), low, high)
                out = twins[i].step(8.0 * a[:4], 1.0 if a[4] >= 0 else -1.0)
                np.testing.assert_allclose(nxt["com"][i].numpy(), twins[i].com, rtol=0, atol=1e-12)
                assert nxt["reward"][i].item() == pytest.approx(out["reward"], abs=1e-12)
                assert nxt["success"][i].item() == out["success"]
                ends[i] = t + 1
            else:
                assert nxt["reward"][i].item() == 0.0 and nxt["done"][i].item()
                for key in ("observation", "com", "step_count", "success", "truncated"):
                    assert torch.equal(nxt[key][i], prev[key][i]), key
        prev = nxt
    assert ends == [1, 3, 6, 12, 12, 12], "successes at steps 1, 3, 6; the rest truncated at 12"


def test_freezing_done_envs_leaves_the_other_envs_bitwise_unchanged():
    """The same actions with done envs reset at once instead: live envs are bit-equal."""
    steps = mixed_rollout(torch.float64)
    env = SoftSnakeEnv(6, max_steps=12, dtype=torch.float64, seed=0)
    td = env.reset(TensorDict({"goal": steps[0][1]["goal"]}, [6]))
    for live, nxt, body in steps:
        out = env.step(td.set("action", nxt["action"]))["next"]
        for key in HASHED:
            assert torch.equal(out[key][live], nxt[key][live]), key
        assert torch.equal(env.body_points()[live], body[live])
        mask = out["done"].clone()
        if mask.any():
            reset_td = env.reset(out.clone().set("_reset", mask))
            out = reset_td.where(mask[:, 0], out.select(*reset_td.keys()))
        td = out


def test_gymnasium_view_after_termination_and_complex_action():
    env = gym.make(GYM_ID)
    env.reset(seed=0, options={"goal": ahead(0.04)})
    go = np.array([0, 0, 0, 0, 1.0])
    obs, reward, terminated, *_ = env.step(go)
    assert terminated and reward > 49.0
    obs2, reward2, terminated2, truncated2, _ = env.step(go)
    assert reward2 == 0.0 and terminated2 and not truncated2 and np.array_equal(obs, obs2)
    with pytest.raises(EnvInputError, match="got dtype torch.complex128"):
        env.step(go + 0.5j)
