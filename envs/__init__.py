"""Soft snake simulator: batched TorchRL env, physics, goal regions, gymnasium wrapper."""

from envs.errors import EnvInputError
from envs.factory import ENV_SETTINGS, action_bounds, make_env
from envs.goals import GOAL_REGIONS, sample_goals
from envs.gym_wrapper import GYM_ID, register_gym_env
from envs.params import SnakeParams
from envs.soft_snake import ACTION_MODES, SoftSnakeEnv, bearing_error, goal_reward

register_gym_env()

__all__ = [
    "ENV_SETTINGS",
    "GYM_ID",
    "ACTION_MODES",
    "EnvInputError",
    "GOAL_REGIONS",
    "SnakeParams",
    "SoftSnakeEnv",
    "action_bounds",
    "bearing_error",
    "goal_reward",
    "make_env",
    "sample_goals",
]
