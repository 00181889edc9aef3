"""Gymnasium view of one soft snake (``gymnasium.make("SoftSnake-v0")``), same physics."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from envs.errors import EnvInputError
from envs.goals import RADIUS_RANGE
from envs.soft_snake import OBS_DIMS, SoftSnakeEnv

GYM_ID = "SoftSnake-v0"


class SoftSnakeGymEnv(gym.Env):
    """Single-env gymnasium wrapper around :class:`~envs.soft_snake.SoftSnakeEnv`.

    Spaces are float32 Boxes matching the TorchRL specs (physics runs in ``dtype``). The
    time limit is the env's own (``truncated`` after ``max_steps``); a step after the episode
    ended changes nothing and returns reward 0 (call ``reset``). ``reset`` accepts
    ``options={"goal": (x, y)}`` (m). ``info`` holds ``success``, ``com``, ``heading``, ``goal``.
    ``render_mode="rgb_array"`` draws the body, the COM path and the goal circle.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        action_mode: str = "paper",
        goal_region: str = "full",
        radius_range: tuple[float, float] = RADIUS_RANGE,
        max_steps: int = 150,
        dtype: torch.dtype = torch.float64,
        render_mode: str | None = None,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.env = SoftSnakeEnv(
            1,
            action_mode=action_mode,
            goal_region=goal_region,
            radius_range=radius_range,
            max_steps=max_steps,
            dtype=dtype,
            seed=0,
        )
        self.render_mode = render_mode
        box = self.env.action_spec.space
        self.action_space = gym.spaces.Box(
            low=box.low[0].numpy().astype(np.float32),
            high=box.high[0].numpy().astype(np.float32),
            dtype=np.float32,
        )
        dim = OBS_DIMS[action_mode]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32)
        self._td: TensorDict | None = None
        self._path: list[np.ndarray] = []

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        reset_td = None
        if options and "goal" in options:
            reset_td = TensorDict({"goal": self._goal_tensor(options["goal"])}, batch_size=[1])
        self._td = self.env.reset(reset_td)
        self._path = [self._td["com"][0].numpy().copy()]
        return self._obs(self._td), self._info(self._td)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        a = torch.as_tensor(np.asarray(action)).reshape(1, -1)
        if a.is_floating_point():  # other dtypes (complex, int) are refused by the env
            a = a.to(self.env.float_dtype)
        self._td.set("action", a)
        nxt = self.env.step(self._td).get("next")
        self._td = nxt
        self._path.append(nxt["com"][0].numpy().copy())
        return (
            self._obs(nxt),
            float(nxt["reward"][0, 0]),
            bool(nxt["terminated"][0, 0]),
            bool(nxt["truncated"][0, 0]),
            self._info(nxt),
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self._td is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from envs.render import draw_rollout, figure_to_rgb

        fig = Figure(figsize=(4, 4))
        FigureCanvasAgg(fig)
        ax = fig.subplots()
        draw_rollout(
            ax,
            np.stack(self._path),
            self._td["goal"][0].numpy(),
            body=self.env.body_points()[0].numpy(),
            success=bool(self._td["success"][0, 0]),
        )
        ax.set_aspect("equal")
        return figure_to_rgb(fig)

    def _goal_tensor(self, goal: Any) -> torch.Tensor:
        """``options["goal"]`` as a [1, 2] tensor; an ``EnvInputError`` unless it is one
        real (x, y) pair (shape (2,) or (1, 2))."""
        try:
            array = np.asarray(goal, dtype=np.float64)
        except (TypeError, ValueError):
            raise EnvInputError(
                f'reset(options={{"goal": ...}}) must be an (x, y) pair of numbers in metres, '
                f"shape (2,), got {goal!r}"
            ) from None
        if array.shape not in ((2,), (1, 2)):
            raise EnvInputError(
                f'reset(options={{"goal": ...}}) must be an (x, y) pair in metres, shape (2,), '
                f"got shape {array.shape}: {goal!r}"
            )
        return torch.as_tensor(array, dtype=self.env.float_dtype).reshape(1, 2)

    @staticmethod
    def _obs(td: TensorDict) -> np.ndarray:
        return td["observation"][0].numpy().astype(np.float32)

    @staticmethod
    def _info(td: TensorDict) -> dict[str, Any]:
        return {
            "success": bool(td["success"][0, 0]),
            "com": td["com"][0].numpy().copy(),
            "heading": float(td["heading"][0]),
            "goal": td["goal"][0].numpy().copy(),
        }


def register_gym_env() -> None:
    """Register ``SoftSnake-v0`` with gymnasium (idempotent)."""
    if GYM_ID not in gym.registry:
        gym.register(id=GYM_ID, entry_point="envs.gym_wrapper:SoftSnakeGymEnv")
