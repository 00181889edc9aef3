"""Batched torch dynamics of the soft snake (docs/design.md section 2), no loop over envs or
elements.

Notation (B envs, N body elements): ``I0[f] = f @ M`` is the mean-zero running integral along
the body, ``theta = Theta + I0[kappa]`` the element angles, ``r = I0[(cos, sin) theta]`` the
element positions relative to the centre of mass. Internal forces are eliminated: the centre
of mass and the mean heading are driven by the anisotropic viscous ground friction alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch._dynamo.utils import counters as dynamo_counters

from envs.params import SnakeParams

#: graphs one compiled dynamics may compile before it fails loudly: two are expected (the first
#: substep's clock as a constant, then the clock as a dynamic float); batch size, dtype and
#: device are fixed per env, and resets change none of them
RECOMPILE_LIMIT = 2


class RecompileError(RuntimeError):
    """The compiled physics compiled more graphs than :data:`RECOMPILE_LIMIT`."""


@dataclass
class SnakeState:
    """Rigid-body state of B snakes; the shape is a known function of the actuation clock.

    Attributes:
        com: centre of mass Xbar, m, [B, 2].
        heading: mean tangent angle Theta, rad (not wrapped), [B].
        com_vel: d Xbar / dt, m/s, [B, 2].
        heading_rate: d Theta / dt, rad/s, [B].
    """

    com: torch.Tensor
    heading: torch.Tensor
    com_vel: torch.Tensor
    heading_rate: torch.Tensor


@dataclass
class Actuation:
    """Actuation of one RL step for B snakes.

    Attributes:
        bias: channel biases b at the end of the step, curvature 1/m, [B, 4].
        bias_prev: biases at the start of the step (linear ramp between the two), [B, 4].
        direction: wave direction c in {-1, +1}, [B].
    """

    bias: torch.Tensor
    bias_prev: torch.Tensor
    direction: torch.Tensor


class SnakeDynamics:
    """Precomputed operators and the semi-implicit Euler integrator for one dtype/device."""

    def __init__(
        self,
        params: SnakeParams,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        compile: bool = False,
    ) -> None:
        """``compile``: run each substep through ``torch.compile`` (inductor fuses its
        elementwise kernels; the first steps compile, at most :data:`RECOMPILE_LIMIT` graphs)."""
        self.p = params
        kw = {"dtype": torch.float64}
        sigma = torch.as_tensor(params.channel_signs(), **kw)  # [4, N]
        m = torch.as_tensor(params.antiderivative_matrix(), **kw)  # [N, N]
        self.i0 = m.to(dtype=dtype, device=device)
        # I0[kappa] = pressure @ (sigma @ M): the curvature is only ever needed integrated.
        self.i0_sigma = (sigma @ m).to(dtype=dtype, device=device)  # [4, N]
        self.phase = (torch.arange(4, **kw) * math.pi / 2).to(dtype=dtype, device=device)
        self.friction_scale = params.density * params.h * params.gravity
        self.compiled = compile
        self.compilations = 0  # graphs compiled by this instance's substep calls
        self._compiled_substep = torch.compile(self.substep, fullgraph=True) if compile else None

    def integrated_curvatures(
        self, t: float | torch.Tensor, act: Actuation
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """I0 of kappa, kappa_t and kappa_tt at clock ``t`` (s, scalar or [B]), each [B, N]."""
        p = self.p
        if isinstance(t, torch.Tensor):
            t = t[:, None]
        arg = act.direction[:, None] * (p.omega * t) + self.phase  # [B, 4]
        sin, cos = torch.sin(arg), torch.cos(arg)
        ramp = act.bias - act.bias_prev
        pressure = torch.stack(
            (
                p.amplitude * sin + act.bias_prev + ramp * (t / p.period),
                (p.amplitude * p.omega) * act.direction[:, None] * cos + ramp / p.period,
                (-p.amplitude * p.omega**2) * sin,
            )
        )  # [3, B, 4]
        out = pressure @ self.i0_sigma  # [3, B, N]
        return out[0], out[1], out[2]

    def shape(self, heading: torch.Tensor, i0_kappa: torch.Tensor) -> torch.Tensor:
        """Element positions relative to the centre of mass, m, [2, B, N] (x then y)."""
        theta = heading[:, None] + i0_kappa
        return torch.stack((torch.cos(theta), torch.sin(theta))) @ self.i0  # [2, B, N]

    def accelerations(
        self,
        state: SnakeState,
        i0_kappa: torch.Tensor,
        i0_kappa_t: torch.Tensor,
        i0_kappa_tt: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """COM acceleration [B, 2] (m/s^2) and heading acceleration [B] (rad/s^2)."""
        p = self.p
        theta = i0_kappa + state.heading[:, None]
        theta_t = i0_kappa_t + state.heading_rate[:, None]
        # fields = [cos, sin, -sin theta_t, cos theta_t, shape-acceleration x, y], written in
        # place (this is the hot loop: fewer temporaries and copies than torch.stack)
        fields = theta.new_empty((6, *theta.shape))
        cos, sin = torch.cos(theta, out=fields[0]), torch.sin(theta, out=fields[1])
        torch.mul(sin, theta_t, out=fields[2]).neg_()
        torch.mul(cos, theta_t, out=fields[3])
        spin2 = theta_t.square_()  # theta_t is not needed any more
        torch.mul(cos, spin2, out=fields[4]).addcmul_(sin, i0_kappa_tt).neg_()
        torch.mul(cos, i0_kappa_tt, out=fields[5]).addcmul_(sin, spin2, value=-1.0)
        # r, shape velocity I0[n^ theta_t], shape acceleration I0[-s^ theta_t^2 + n^ I0[kappa_tt]]
        rx, ry, ux, uy, ax, ay = (fields @ self.i0).unbind(0)
        ux += state.com_vel[:, 0:1]
        uy += state.com_vel[:, 1:2]
        # f = -rho h g (mu_t u_n n^ + mu_f u_s s^), n^ = (-sin, cos), s^ = (cos, sin)
        gn = (uy * cos).sub_(ux * sin).mul_(-self.friction_scale * p.mu_transverse)
        gs = (ux * cos).add_(uy * sin).mul_(-self.friction_scale * p.mu_forward)
        fx = (gs * cos).sub_(gn * sin)
        fy = (gs * sin).add_(gn * cos)
        com_acc = torch.stack((fx.sum(-1), fy.sum(-1)), -1) / (p.density * p.length)
        torque = (rx * fy).sub_(ry * fx).sum(-1) / (p.density * p.h)
        inertial = (rx * ay).sub_(ry * ax).sum(-1)
        heading_acc = (torque - inertial) / (rx * rx).add_(ry * ry).sum(-1)
        return com_acc, heading_acc

    def substep(
        self,
        t: float,
        state: SnakeState,
        act: Actuation,
        goal: torch.Tensor,
        running: torch.Tensor,
    ) -> tuple[SnakeState, torch.Tensor]:
        """One semi-implicit Euler substep at clock ``t`` (s) for the ``running`` envs ([B]
        bool; the others keep their state); returns the new state and which running envs
        came within ``goal_tolerance`` of ``goal`` ([B] bool)."""
        h = running.to(state.com.dtype) * self.p.dt  # substep length, 0 for stopped envs
        i0k, i0k_t, i0k_tt = self.integrated_curvatures(t, act)
        com = state.com + state.com_vel * h[:, None]
        heading = state.heading + state.heading_rate * h
        moved = SnakeState(com, heading, state.com_vel, state.heading_rate)
        com_acc, heading_acc = self.accelerations(moved, i0k, i0k_t, i0k_tt)
        com_vel = state.com_vel + com_acc * h[:, None]
        heading_rate = state.heading_rate + heading_acc * h
        reached = running & ((com - goal).norm(dim=-1) <= self.p.goal_tolerance)
        return SnakeState(com, heading, com_vel, heading_rate), reached

    def _counted_substep(self, *args) -> tuple[SnakeState, torch.Tensor]:
        """:meth:`substep` compiled; a :class:`RecompileError` past :data:`RECOMPILE_LIMIT`."""
        graphs = dynamo_counters["stats"]
        before = graphs["unique_graphs"]
        out = self._compiled_substep(*args)
        self.compilations += graphs["unique_graphs"] - before
        if self.compilations > RECOMPILE_LIMIT:
            raise RecompileError(
                f"the compiled snake physics compiled {self.compilations} graphs (limit "
                f"{RECOMPILE_LIMIT}): something changes between steps that should not (run "
                "with TORCH_LOGS=recompiles to see the guard); use compile_physics=False"
            )
        return out

    def step(
        self, state: SnakeState, act: Actuation, goal: torch.Tensor, active: torch.Tensor
    ) -> tuple[SnakeState, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Integrate one actuation period (``n_substeps`` substeps of semi-implicit Euler).

        Envs with ``active`` False ([B] bool) do not move. An env whose COM comes within
        ``goal_tolerance`` of ``goal`` ([B, 2], m) stops at that substep.

        Returns:
            new state, success [B] bool, substeps run [B] int64, clock at the stop [B] (s).
        """
        dt = self.p.dt
        running = active.clone()
        success = torch.zeros_like(active)
        n_sub = torch.zeros(active.shape, dtype=torch.int64, device=active.device)
        substep = self._counted_substep if self.compiled else self.substep
        for k in range(self.p.n_substeps):
            if not bool(running.any()):
                break
            state, reached = substep(k * dt, state, act, goal, running)
            n_sub += running
            success |= reached
            running &= ~reached
        clock = n_sub.to(state.com.dtype) * dt
        return state, success, n_sub, clock
