"""``SoftSnakeEnv``: the batched soft snake goal-reaching task as a TorchRL ``EnvBase``."""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from envs.errors import EnvInputError
from envs.goals import RADIUS_RANGE, check_goal_region, check_radius_range, sample_goals
from envs.params import SnakeParams
from envs.physics import Actuation, SnakeDynamics, SnakeState

ActionMode = Literal["paper", "two_bias"]
ACTION_MODES: tuple[str, ...] = ("paper", "two_bias")
#: action / observation sizes per action mode
ACTION_DIMS = {"paper": 5, "two_bias": 3}
OBS_DIMS = {"paper": 11, "two_bias": 7}


def action_bounds(
    action_mode: str = "paper", dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """The env action box ``(low, high)`` of ``action_mode``, each ``[act_dim]`` (env units):
    the ``paper`` mode's four amplitudes in [0, 1] and a bias in [-1, 1]; [-1, 1] otherwise."""
    act_dim = ACTION_DIMS[action_mode]
    if action_mode == "paper":
        low = torch.tensor([0.0, 0.0, 0.0, 0.0, -1.0], dtype=dtype)
    else:
        low = -torch.ones(act_dim, dtype=dtype)
    return low, torch.ones(act_dim, dtype=dtype)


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


def _positive_int(name: str, value: object, example: str) -> int:
    """``value`` as an int, or an ``EnvInputError`` unless it is an integer >= 1 (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise EnvInputError(
            f"{name} must be an int >= 1, got {value!r} ({type(value).__name__}); "
            f"pass e.g. {name}={example}"
        )
    return int(value)


def _where(mask: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
    """``new`` where ``mask`` ([B] bool) else ``old``, for tensors [B, ...]."""
    return torch.where(mask.view(-1, *(1,) * (new.dim() - 1)), new, old)


def _wrap(x: torch.Tensor) -> torch.Tensor:
    return x - (2.0 * math.pi) * torch.ceil((x - math.pi) / (2.0 * math.pi))


def goal_reward(
    dist: torch.Tensor, dist0: torch.Tensor, err: torch.Tensor, success: torch.Tensor
) -> torch.Tensor:
    """Reward of docs/design.md section 3.3 from distance d, initial distance d0, bearing error
    and success."""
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

    Out-of-range actions are clipped to the action spec's bounds; an action with NaN/inf, of
    the wrong shape or not of a real floating dtype raises ``EnvInputError`` (a ``ValueError``).

    After done: an env that is done (terminated or truncated) is frozen until it is reset: a
    step leaves its state, observation and ``step_count`` unchanged, its reward is 0 and its
    done flags stay set, while the other envs of the batch step normally. Reset done envs as
    TorchRL expects (``reset`` with a ``"_reset"`` mask, or ``step_and_maybe_reset``). A
    TorchRL ``"_step"`` mask ([B] or [B, 1] bool) in the step input freezes the envs it is
    False for in the same way.

    Besides ``observation``, every step writes ``success`` ([B, 1] bool), ``goal`` ([B, 2], m),
    ``com`` ([B, 2], m), ``heading`` ([B], rad, not wrapped), ``com_vel`` ([B, 2], m/s),
    ``heading_rate`` ([B], rad/s) and ``step_count`` ([B, 1]). ``terminated`` = success,
    ``truncated`` = the ``max_steps`` limit without success.

    Reset with given goals: ``env.reset(TensorDict({"goal": goals}, env.batch_size))``
    (goals [B, 2] in metres); otherwise goals are sampled from ``goal_region`` with the env's
    own generator (``env.set_seed``). Partial resets follow TorchRL's ``"_reset"`` mask. A
    given goal must be farther than ``params.goal_tolerance`` from the start (the origin), and
    with ``strict_goals`` inside the ``radius_range`` annulus (1e-6 m slack); else reset raises
    ``EnvInputError``. The ``goal_region`` sector only steers sampling.

    ``compile_physics=True`` runs each integration substep through ``torch.compile`` (for
    large batches; the first step compiles for seconds; equal to the eager path to float
    rounding, about 1e-15 in float64). TorchRL's own ``compile=`` keyword compiles the whole
    ``step_and_maybe_reset`` instead.

    Args:
        batch_size: number of envs B (an int >= 1 or a 1-element sequence).
        action_mode: ``"paper"`` or ``"two_bias"``.
        goal_region: ``"full"``, ``"left"`` (x < 0) or ``"right"`` (x > 0) half of the annulus.
        radius_range: goal radius range (low, high), m, with goal_tolerance < low <= high.
        max_steps: time limit in RL steps (an int >= 1).
        dtype: float dtype of the physics and of every float entry.
        device: torch device.
        params: physical constants (defaults of docs/design.md section 2.1).
        seed: seed of the goal generator (random if None).
        strict_goals: refuse given goals outside the ``radius_range`` annulus.
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int | Sequence[int] = 1,
        action_mode: ActionMode = "paper",
        goal_region: str = "full",
        radius_range: tuple[float, float] = RADIUS_RANGE,
        max_steps: int = 150,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        params: SnakeParams | None = None,
        seed: int | None = None,
        strict_goals: bool = False,
        compile_physics: bool = False,
    ) -> None:
        size = tuple(batch_size) if isinstance(batch_size, Sequence) else (batch_size,)
        if len(size) != 1:
            raise EnvInputError(
                f"batch_size must be an int B or a 1-element sequence [B], got {batch_size!r}"
            )
        n = _positive_int("batch_size", size[0], "8")
        if action_mode not in ACTION_MODES:
            raise EnvInputError(f"unknown action_mode {action_mode!r}; valid: {list(ACTION_MODES)}")
        if dtype not in (torch.float32, torch.float64):
            raise EnvInputError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        self.max_steps = _positive_int("max_steps", max_steps, "150")
        self.params = params or SnakeParams()
        self.radius_range = check_radius_range(radius_range)
        if self.radius_range[0] <= self.params.goal_tolerance:
            raise EnvInputError(
                f"radius_range low {self.radius_range[0]} m must exceed goal_tolerance "
                f"{self.params.goal_tolerance} m (such a goal is reached before the first "
                "step); pass e.g. radius_range=(0.3, 0.8)"
            )
        super().__init__(device=device, batch_size=torch.Size((n,)))
        self.action_mode = action_mode
        self.goal_region = check_goal_region(goal_region)
        self.strict_goals = bool(strict_goals)
        self.float_dtype = dtype
        self.dynamics = SnakeDynamics(
            self.params, dtype=dtype, device=self.device, compile=compile_physics
        )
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
        low, high = action_bounds(self.action_mode, dt)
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
            goal = goal.to(device=dev)
        else:
            goal = self._check_goal(goal, mask)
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
        self._dist0 = torch.where(m2, (self._goal - self._state.com).norm(dim=-1), self._dist0)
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

    def _check_goal(self, goal: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Given goals [B, 2] (m) as the env's dtype; those of the envs reset (``mask`` [B])
        must be finite, farther than ``goal_tolerance`` from the origin and, with
        ``strict_goals``, in the annulus."""
        if goal.shape != (self.n_envs, 2):
            raise EnvInputError(
                f"goal must have shape [B, 2] = [{self.n_envs}, 2] (m), got {tuple(goal.shape)}"
            )
        if goal.is_complex():
            raise EnvInputError(f"goal must be real (m), got dtype {goal.dtype}")
        goal = goal.to(device=self.device, dtype=self.float_dtype)
        if not bool(torch.isfinite(goal).all()):
            raise EnvInputError("goal contains NaN or inf")
        radius = goal.double().norm(dim=-1)
        tol, (lo, hi) = self.params.goal_tolerance, self.radius_range
        bad = mask & (radius <= tol)
        if self.strict_goals:
            bad |= mask & ((radius < lo - 1e-6) | (radius > hi + 1e-6))
        if bool(bad.any()):
            i = int(bad.nonzero()[0, 0])
            where = f"goal {tuple(goal[i].tolist())} m of env {i} (radius {radius[i]:.4g} m)"
            if radius[i] <= tol:
                raise EnvInputError(
                    f"{where} is within goal_tolerance {tol} m of the start (0, 0): it is "
                    "reached before the first step; pass goals farther from the origin, e.g. "
                    f"in the annulus radius_range={self.radius_range} m"
                )
            raise EnvInputError(
                f"{where} is outside the annulus radius_range={self.radius_range} m "
                "(strict_goals=True); pass goals inside it, or build the env with "
                "strict_goals=False or a wider radius_range"
            )
        return goal

    # ------------------------------------------------------------------ step
    def decode_action(
        self, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Channel biases [B, 4] (1/m), biases in observation units and direction [B] (+-1).

        The action ([B, action_dim]) is validated (shape, real floating dtype, finite values)
        and clipped to the spec's bounds.
        """
        if action.shape != self.action_spec.shape:
            raise EnvInputError(self._action_shape_message(action.shape))
        if not action.is_floating_point():
            raise EnvInputError(
                f"action must be a real floating tensor, got dtype {action.dtype}; convert "
                f"it explicitly, e.g. action.to({self.float_dtype})"
            )
        if not bool(torch.isfinite(action).all()):
            raise EnvInputError("action contains NaN or inf")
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

    def _action_shape_message(self, got: Sequence[int]) -> str:
        a_dim = ACTION_DIMS[self.action_mode]
        return (
            f"action must have shape [B, {a_dim}] = [{self.n_envs}, {a_dim}] in "
            f"{self.action_mode!r} mode, got {tuple(got)}"
        )

    def _assert_tensordict_shape(self, tensordict: TensorDictBase) -> None:
        """TorchRL's input check, as an ``EnvInputError`` naming the expected shapes."""
        if tensordict.batch_size != self.batch_size:
            action = tensordict.get("action", None)
            got = "" if action is None else f"; {self._action_shape_message(action.shape)}"
            raise EnvInputError(
                f"the input tensordict must have batch_size {list(self.batch_size)} "
                f"(env.batch_size), got {list(tensordict.batch_size)}{got}; build it with "
                "TensorDict({'action': action}, batch_size=env.batch_size)"
            )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        bias, bias_obs, direction = self.decode_action(tensordict.get("action"))
        live = ~(self._success | (self._step_count >= self.max_steps))[:, 0]  # [B]: not done
        partial = tensordict.get("_step", None)  # TorchRL partial step mask
        if partial is not None:
            live = live & partial.reshape(self.n_envs).to(self.device, torch.bool)
        act = Actuation(bias, self._bias, direction)
        state, success, _, clock = self.dynamics.step(self._state, act, self._goal, live)
        old = self._state
        self._state = SnakeState(
            *(_where(live, getattr(state, f), getattr(old, f)) for f in old.__dataclass_fields__)
        )
        self._clock = _where(live, clock, self._clock)
        last = self._last_act
        self._last_act = Actuation(
            *(_where(live, getattr(act, f), getattr(last, f)) for f in last.__dataclass_fields__)
        )
        self._bias = _where(live, bias, self._bias)
        self._bias_obs_prev = _where(live, self._bias_obs, self._bias_obs_prev)
        self._bias_obs = _where(live, bias_obs, self._bias_obs)
        self._step_count = self._step_count + live[:, None]
        self._success = _where(live, success[:, None], self._success)
        truncated = (self._step_count >= self.max_steps) & ~self._success
        out = self._observe()
        delta = self._goal - self._state.com
        reward = goal_reward(delta.norm(dim=-1), self._dist0, out["observation"][:, 2], success)
        reward = torch.where(live, reward, 0.0)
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
