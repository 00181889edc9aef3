"""``SoftSnakeEnv``: the batched soft snake goal-reaching task as a TorchRL ``EnvBase``."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.goals import check_goal_region, check_radius_range, sample_goals
from envs.params import SnakeParams
from envs.physics import Actuation, SnakeDynamics, SnakeState

ActionMode = Literal["paper", "two_bias"]
ACTION_MODES: tuple[str, ...] = ("paper", "two_bias")
#: action / observation sizes per action mode
ACTION_DIMS = {"paper": 5, "two_bias": 3}
OBS_DIMS = {"paper": 11, "two_bias": 7}
#: reward weights: r = -(DIST_WEIGHT d/d0 + |dtheta|/pi) + SUCCESS_BONUS 1[success]
DIST_WEIGHT = 0.15
SUCCESS_BONUS = 50.0


def bearing_error(delta: torch.Tensor, heading: torch.Tensor) -> torch.Tensor:
    """Goal bearing minus heading, wrapped to (-pi, pi] then folded into [-pi/2, pi/2], [B].

    ``delta`` = goal - COM, [B, 2] (m); ``heading`` = mean tangent angle, [B] (rad).
    """
    err = _wrap(torch.atan2(delta[:, 1], delta[:, 0]) - _wrap(heading))
    err = torch.where(err > math.pi / 2, err - math.pi, err)
    return torch.where(err < -math.pi / 2, err + math.pi, err)


def _fresh_seed() -> int:
    """An OS-entropy seed: unseeded envs never touch (or re-seed) the global torch RNG."""
    return int.from_bytes(os.urandom(4), "little") >> 1


def _wrap(x: torch.Tensor) -> torch.Tensor:
    return x - (2.0 * math.pi) * torch.ceil((x - math.pi) / (2.0 * math.pi))


def goal_reward(
    dist: torch.Tensor, dist0: torch.Tensor, err: torch.Tensor, success: torch.Tensor
) -> torch.Tensor:
    """Reward of DESIGN.md 2.3 from distance d, initial distance d0, bearing error, success."""
    return -(DIST_WEIGHT * dist / dist0 + err.abs() / math.pi) + SUCCESS_BONUS * success


class SoftSnakeEnv(EnvBase):
    """Batched goal reaching with a planar pneumatic soft snake (Hu-Shelley slithering model).

    One step is one actuation period T = 1 s, integrated with 20 substeps; an env whose COM
    comes within 0.03 m of its goal stops mid-period with ``success`` and ``terminated``.

    Action modes:
        ``"paper"`` (default): action (b1, b2, b3, b4, c) with b_i in [0, 1] and c in [-1, 1]
        (direction = +1 if c >= 0 else -1); channel biases are ell * b_i (ell = 8 1/m).
        Observation (11): [dx, dy, dtheta, b1..b4, b1_prev..b4_prev].
        ``"two_bias"``: action (a1, a2, a3) in [-1, 1]^3; biases (8 a1, 8 a2, 0, 0), direction
        sign(a3). Observation (7): [dx, dy, dtheta, B1, B2, B1_prev, B2_prev] in 1/m.
        dx, dy = goal - COM (m); dtheta = folded bearing error (rad, in [-pi/2, pi/2]).

    Out-of-range actions are clipped to the action spec's bounds; an action with NaN/inf or of
    the wrong shape raises ``ValueError``.

    Besides ``observation``, every step writes ``success`` ([B, 1] bool), ``goal`` ([B, 2], m),
    ``com`` ([B, 2], m), ``heading`` ([B], rad, not wrapped), ``com_vel`` ([B, 2], m/s),
    ``heading_rate`` ([B], rad/s) and ``step_count`` ([B, 1]). ``terminated`` = success,
    ``truncated`` = the ``max_steps`` limit without success.

    Reset with given goals: ``env.reset(TensorDict({"goal": goals}, env.batch_size))``
    (goals [B, 2] in metres); otherwise goals are sampled from ``goal_region`` with the env's
    own generator (``env.set_seed``). Partial resets follow TorchRL's ``"_reset"`` mask.

    Args:
        batch_size: number of envs B (an int or a 1-element sequence).
        action_mode: ``"paper"`` or ``"two_bias"``.
        goal_region: ``"full"``, ``"left"`` (x < 0) or ``"right"`` (x > 0) half of the annulus.
        radius_range: goal radius range, m.
        max_steps: time limit in RL steps.
        dtype: float dtype of the physics and of every float entry.
        device: torch device.
        params: physical constants (defaults of DESIGN.md 2.1).
        seed: seed of the goal generator (random if None).
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int | Sequence[int] = 1,
        action_mode: ActionMode = "paper",
        goal_region: str = "full",
        radius_range: tuple[float, float] = (0.3, 0.8),
        max_steps: int = 150,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        params: SnakeParams | None = None,
        seed: int | None = None,
    ) -> None:
        if isinstance(batch_size, int):
            batch_size = (batch_size,)
        batch_size = torch.Size(batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size must be a positive int (B), got {tuple(batch_size)}")
        if action_mode not in ACTION_MODES:
            raise ValueError(f"unknown action_mode {action_mode!r}; valid: {list(ACTION_MODES)}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        super().__init__(device=device, batch_size=batch_size)
        self.action_mode = action_mode
        self.goal_region = check_goal_region(goal_region)
        self.radius_range = check_radius_range(radius_range)
        self.max_steps = int(max_steps)
        self.params = params or SnakeParams()
        self.float_dtype = dtype
        self.dynamics = SnakeDynamics(self.params, dtype=dtype, device=self.device)
        self._rng = torch.Generator()  # CPU: the same goals on every device
        self._make_specs()
        self._init_state()
        self.set_seed(_fresh_seed() if seed is None else seed)

    @property
    def n_envs(self) -> int:
        """Number of envs B."""
        return self.batch_size[0]

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        bs, dev, dt = self.batch_size, self.device, self.float_dtype
        a_dim, o_dim = ACTION_DIMS[self.action_mode], OBS_DIMS[self.action_mode]
        if self.action_mode == "paper":
            low = torch.tensor([0.0, 0.0, 0.0, 0.0, -1.0], dtype=dt)
        else:
            low = -torch.ones(a_dim, dtype=dt)
        high = torch.ones(a_dim, dtype=dt)
        self.action_spec = Bounded(
            low=low.expand(*bs, a_dim).to(dev), high=high.expand(*bs, a_dim).to(dev), dtype=dt
        )

        def flag() -> Categorical:
            return Categorical(2, shape=(*bs, 1), dtype=torch.bool, device=dev)

        def real(*shape: int) -> Unbounded:
            return Unbounded(shape=(*bs, *shape), dtype=dt, device=dev)

        self.observation_spec = Composite(
            observation=real(o_dim),
            goal=real(2),
            com=real(2),
            heading=real(),
            com_vel=real(2),
            heading_rate=real(),
            success=flag(),
            step_count=Bounded(0, self.max_steps, shape=(*bs, 1), dtype=torch.int64, device=dev),
            shape=bs,
            device=dev,
        )
        self.reward_spec = real(1)
        self.done_spec = Composite(
            done=flag(), terminated=flag(), truncated=flag(), shape=bs, device=dev
        )

    # ------------------------------------------------------------------ state
    def _init_state(self) -> None:
        n, dev, dt = self.n_envs, self.device, self.float_dtype
        bias_obs_dim = (OBS_DIMS[self.action_mode] - 3) // 2

        def zeros(*shape: int, dtype: torch.dtype = dt) -> torch.Tensor:
            return torch.zeros(n, *shape, dtype=dtype, device=dev)

        self._state = SnakeState(zeros(2), zeros(), zeros(2), zeros())
        self._goal = zeros(2)
        self._dist0 = torch.ones(n, dtype=dt, device=dev)
        self._bias = zeros(4)  # channel biases of the last step, 1/m
        self._bias_obs = zeros(bias_obs_dim)  # the same, in observation units
        self._bias_obs_prev = zeros(bias_obs_dim)
        self._step_count = zeros(1, dtype=torch.int64)
        self._success = zeros(1, dtype=torch.bool)
        self._last_act = Actuation(zeros(4), zeros(4), torch.ones(n, dtype=dt, device=dev))
        self._clock = zeros()  # actuation clock where the last step stopped, s

    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(_fresh_seed() if seed is None else int(seed))

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n, dev, dt = self.n_envs, self.device, self.float_dtype
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(n, dtype=torch.bool, device=dev) if mask is None else mask.reshape(n)
        goal = None if tensordict is None else tensordict.get("goal", None)
        if goal is None:
            goal = sample_goals(n, self.goal_region, self.radius_range, self._rng, dt)
        goal = self._check_goal(goal)
        p = self.params
        m1, m2 = mask[:, None], mask
        s = self._state
        self._state = SnakeState(
            com=torch.where(m1, 0.0, s.com),
            heading=torch.where(m2, p.initial_heading, s.heading),
            com_vel=torch.where(m1, 0.0, s.com_vel),
            heading_rate=torch.where(m2, 0.0, s.heading_rate),
        )
        self._goal = torch.where(m1, goal, self._goal)
        self._dist0 = torch.where(
            m2, (self._goal - self._state.com).norm(dim=-1).clamp_min(1e-12), self._dist0
        )
        for name in ("_bias", "_bias_obs", "_bias_obs_prev"):
            setattr(self, name, torch.where(m1, 0.0, getattr(self, name)))
        self._step_count = torch.where(m1, 0, self._step_count)
        self._success = self._success & ~m1
        a = self._last_act
        self._last_act = Actuation(
            torch.where(m1, 0.0, a.bias),
            torch.where(m1, 0.0, a.bias_prev),
            torch.where(m2, 1.0, a.direction),
        )
        self._clock = torch.where(m2, 0.0, self._clock)
        out = self._observe()
        done = self._success | (self._step_count >= self.max_steps)
        out.update({"done": done, "terminated": self._success, "truncated": done & ~self._success})
        return out

    def _check_goal(self, goal: torch.Tensor) -> torch.Tensor:
        if goal.shape != (self.n_envs, 2):
            raise ValueError(
                f"goal must have shape [B, 2] = [{self.n_envs}, 2] (m), got {tuple(goal.shape)}"
            )
        goal = goal.to(device=self.device, dtype=self.float_dtype)
        if not bool(torch.isfinite(goal).all()):
            raise ValueError("goal contains NaN or inf")
        return goal

    # ------------------------------------------------------------------ step
    def decode_action(
        self, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Channel biases [B, 4] (1/m), biases in observation units and direction [B] (+-1).

        The action is validated (shape, finite values) and clipped to the spec's bounds.
        """
        a_dim = ACTION_DIMS[self.action_mode]
        if action.shape != (self.n_envs, a_dim):
            raise ValueError(
                f"action must have shape [B, {a_dim}] = [{self.n_envs}, {a_dim}] in "
                f"{self.action_mode!r} mode, got {tuple(action.shape)}"
            )
        if not bool(torch.isfinite(action).all()):
            raise ValueError("action contains NaN or inf")
        action = action.to(self.float_dtype)
        spec = self.action_spec
        action = torch.maximum(torch.minimum(action, spec.space.high), spec.space.low)
        direction = torch.where(action[:, -1] >= 0, 1.0, -1.0).to(self.float_dtype)
        ell = self.params.bias_gain
        if self.action_mode == "paper":
            bias_obs = action[:, :4]
            bias = ell * bias_obs
        else:
            bias_obs = ell * action[:, :2]
            bias = torch.cat((bias_obs, torch.zeros_like(bias_obs)), -1)
        return bias, bias_obs, direction

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        bias, bias_obs, direction = self.decode_action(tensordict.get("action"))
        act = Actuation(bias, self._bias, direction)
        active = torch.ones(self.n_envs, dtype=torch.bool, device=self.device)
        self._state, success, _, self._clock = self.dynamics.step(
            self._state, act, self._goal, active
        )
        self._last_act = act
        self._bias = bias
        self._bias_obs_prev, self._bias_obs = self._bias_obs, bias_obs
        self._step_count = self._step_count + 1
        self._success = success[:, None]
        truncated = (self._step_count >= self.max_steps) & ~self._success
        out = self._observe()
        delta = self._goal - self._state.com
        reward = goal_reward(delta.norm(dim=-1), self._dist0, out["observation"][:, 2], success)
        out.update(
            {
                "reward": reward[:, None],
                "done": self._success | truncated,
                "terminated": self._success,
                "truncated": truncated,
            }
        )
        return out

    def _observe(self) -> TensorDict:
        s = self._state
        delta = self._goal - s.com
        err = bearing_error(delta, s.heading)
        obs = torch.cat((delta, err[:, None], self._bias_obs, self._bias_obs_prev), -1)
        return TensorDict(
            {
                "observation": obs,
                "goal": self._goal,
                "com": s.com,
                "heading": s.heading,
                "com_vel": s.com_vel,
                "heading_rate": s.heading_rate,
                "success": self._success,
                "step_count": self._step_count,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    # ------------------------------------------------------------------ helpers
    def body_points(self) -> torch.Tensor:
        """Positions of the N body elements now, m, [B, N, 2] (for rendering)."""
        i0_kappa, _, _ = self.dynamics.integrated_curvatures(self._clock, self._last_act)
        r = self.dynamics.shape(self._state.heading, i0_kappa)  # [2, B, N]
        return self._state.com[:, None, :] + r.permute(1, 2, 0)
