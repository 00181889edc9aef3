"""Soft snake simulator: batched TorchRL env, physics, goal regions, gymnasium wrapper."""

from envs.errors import EnvInputError
from envs.goals import GOAL_REGIONS, sample_goals
from envs.gym_wrapper import GYM_ID, register_gym_env
from envs.params import SnakeParams
from envs.soft_snake import ACTION_MODES, SoftSnakeEnv, bearing_error, goal_reward

register_gym_env()

__all__ = [
    "GYM_ID",
    "ACTION_MODES",
    "EnvInputError",
    "GOAL_REGIONS",
    "SnakeParams",
    "SoftSnakeEnv",
    "bearing_error",
    "goal_reward",
    "sample_goals",
]
