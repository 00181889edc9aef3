"""A straightforward per-env NumPy float64 implementation of the soft snake model.

It is the simulator's oracle twin: tests compare the batched torch env with it, and
``make bench`` uses it as the speed baseline. It follows docs/design.md section 2 line by line and
is deliberately unoptimised (one env, vectorised over body elements only).
"""

from __future__ import annotations

import math

import numpy as np

from envs.params import SnakeParams


def bearing_error(delta: np.ndarray, heading: float) -> float:
    """Goal bearing relative to the heading, wrapped to (-pi, pi] then folded into [-pi/2, pi/2]."""
    err = math.atan2(delta[1], delta[0]) - _wrap(heading)
    err = _wrap(err)
    if err > math.pi / 2:
        err -= math.pi
    elif err < -math.pi / 2:
        err += math.pi
    return err


def _wrap(x: float) -> float:
    return x - 2.0 * math.pi * math.ceil((x - math.pi) / (2.0 * math.pi))


class NumpySnake:
    """One soft snake, float64. Biases ``b`` are curvatures (1/m) of the four channels."""

    def __init__(self, params: SnakeParams | None = None) -> None:
        self.p = params or SnakeParams()
        self.sigma = self.p.channel_signs()  # [4, N]
        self.m = self.p.antiderivative_matrix()  # [N, N]
        self.phase = np.arange(4) * math.pi / 2
        self.reset(np.zeros(2))

    def reset(self, goal: np.ndarray) -> None:
        """Initial pose of docs/design.md section 2.7 with a given goal (m)."""
        self.goal = np.asarray(goal, dtype=np.float64)
        self.com = np.zeros(2)
        self.heading = self.p.initial_heading
        self.com_vel = np.zeros(2)
        self.heading_rate = 0.0
        self.b_prev = np.zeros(4)
        self.d0 = float(np.linalg.norm(self.goal - self.com))

    def _i0(self, f: np.ndarray) -> np.ndarray:
        return f @ self.m

    def _curvatures(self, t: float, b: np.ndarray, c: float):
        p = self.p
        arg = c * p.omega * t + self.phase
        pressure = p.amplitude * np.sin(arg) + self.b_prev + (b - self.b_prev) * t / p.period
        pressure_t = p.amplitude * c * p.omega * np.cos(arg) + (b - self.b_prev) / p.period
        pressure_tt = -p.amplitude * p.omega**2 * np.sin(arg)
        return pressure @ self.sigma, pressure_t @ self.sigma, pressure_tt @ self.sigma

    def _accelerations(self, kappa, kappa_t, kappa_tt):
        p = self.p
        theta = self.heading + self._i0(kappa)
        tangent = np.stack([np.cos(theta), np.sin(theta)], axis=-1)  # [N, 2]
        normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
        r = self._i0(tangent.T).T  # [N, 2]
        theta_t = self.heading_rate + self._i0(kappa_t)
        u = self.com_vel + self._i0((normal * theta_t[:, None]).T).T
        u_n = (u * normal).sum(-1, keepdims=True)
        u_s = (u * tangent).sum(-1, keepdims=True)
        force = (
            -p.density
            * p.h
            * p.gravity
            * (p.mu_transverse * u_n * normal + p.mu_forward * u_s * tangent)
        )
        com_acc = force.sum(0) / (p.density * p.length)
        shape_acc = -tangent * theta_t[:, None] ** 2 + normal * self._i0(kappa_tt)[:, None]
        r_dd0 = self._i0(shape_acc.T).T
        cross_f = r[:, 0] * force[:, 1] - r[:, 1] * force[:, 0]
        cross_a = r[:, 0] * r_dd0[:, 1] - r[:, 1] * r_dd0[:, 0]
        heading_acc = (cross_f.sum() / (p.density * p.h) - cross_a.sum()) / (r**2).sum()
        return com_acc, heading_acc

    def step(self, b: np.ndarray, c: float) -> dict:
        """One RL step (up to ``n_substeps`` substeps): biases ``b`` [4] (1/m), direction c."""
        p = self.p
        b = np.asarray(b, dtype=np.float64)
        t, success, n_sub = 0.0, False, 0
        for _ in range(p.n_substeps):
            kappa, kappa_t, kappa_tt = self._curvatures(t, b, c)
            self.com = self.com + self.com_vel * p.dt
            self.heading = self.heading + self.heading_rate * p.dt
            com_acc, heading_acc = self._accelerations(kappa, kappa_t, kappa_tt)
            self.com_vel = self.com_vel + com_acc * p.dt
            self.heading_rate = self.heading_rate + heading_acc * p.dt
            t += p.dt
            n_sub += 1
            if np.linalg.norm(self.goal - self.com) <= p.goal_tolerance:
                success = True
                break
        self.b_prev = b
        delta = self.goal - self.com
        err = bearing_error(delta, self.heading)
        dist = float(np.linalg.norm(delta))
        reward = -(0.15 * dist / self.d0 + abs(err) / math.pi) + 50.0 * success
        return {
            "delta": delta,
            "bearing_error": err,
            "reward": reward,
            "success": success,
            "n_substeps": n_sub,
        }
