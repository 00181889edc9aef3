"""The compiled physics path (``SoftSnakeEnv(..., compile_physics=True)``): equal to the eager
path in float64, across resets and partial resets, without recompiling."""

from __future__ import annotations

import shutil

import pytest
import torch

from envs import physics
from envs.soft_snake import SoftSnakeEnv

pytestmark = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None,
    reason="torch.compile (inductor) needs a C compiler on the CPU",
)


def _rollout(env: SoftSnakeEnv, steps: int, seed: int = 0) -> list[torch.Tensor]:
    """Observations of ``steps`` random-action steps, done envs reset (a partial reset)."""
    g = torch.Generator().manual_seed(seed)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    td, seen = env.reset(), []
    for _ in range(steps):
        u = torch.rand(low.shape, generator=g, dtype=low.dtype)
        td.set("action", low + u * (high - low))
        out, td = env.step_and_maybe_reset(td)
        seen.append(out["next", "observation"].clone())
    return seen


@pytest.mark.slow  # torch.compile (opt-in compile_physics); test_env_parity: the eager path
def test_compiled_physics_equals_eager_in_float64_across_partial_resets():
    kwargs = {"dtype": torch.float64, "seed": 1, "max_steps": 6}  # done every 6 steps
    eager = _rollout(SoftSnakeEnv(16, **kwargs), 30)
    env = SoftSnakeEnv(16, compile_physics=True, **kwargs)
    compiled = _rollout(env, 30)
    worst = max((a - b).abs().max().item() for a, b in zip(eager, compiled, strict=True))
    assert worst <= 1e-12
    assert 1 <= env.dynamics.compilations <= physics.RECOMPILE_LIMIT
    settled = env.dynamics.compilations
    _rollout(env, 12, seed=2)  # more resets, other actions: no new graph
    assert env.dynamics.compilations == settled


@pytest.mark.slow  # torch.compile (opt-in compile_physics); test_env_parity: the eager path
def test_a_recompile_past_the_limit_fails_loudly(monkeypatch):
    monkeypatch.setattr(physics, "RECOMPILE_LIMIT", 0)
    torch._dynamo.reset()  # compile anew, so this instance counts its graphs
    env = SoftSnakeEnv(4, dtype=torch.float64, seed=0, compile_physics=True)
    with pytest.raises(physics.RecompileError, match="compile_physics=False"):
        _rollout(env, 1)
