"""Parity of the batched torch simulator with the released model's reference trajectories."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from envs import SoftSnakeEnv
from envs.numpy_reference import NumpySnake

ATOL = 1e-9


def _run_reference_cases(ref: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Run every case in one batched two_bias float64 env; return per-step arrays [K, T, ...]."""
    k, t_max = ref["actions"].shape[:2]
    env = SoftSnakeEnv(k, action_mode="two_bias", dtype=torch.float64)
    td = env.reset(TensorDict({"goal": torch.as_tensor(ref["goals"])}, batch_size=[k]))
    out: dict[str, list] = {"obs0": td["observation"].numpy()}
    keys = ("com", "heading", "com_vel", "heading_rate", "observation", "reward", "done", "success")
    for key in keys:
        out[key] = []
    for t in range(t_max):
        td["action"] = torch.as_tensor(ref["actions"][:, t])
        td = env.step(td)["next"]
        for key in keys:
            out[key].append(td[key].numpy().copy())
    return {key: np.stack(v, 1) if key != "obs0" else v for key, v in out.items()}


def test_two_bias_float64_matches_reference_per_step(reference):
    ref = reference
    got = _run_reference_cases(ref)
    lengths = ref["lengths"]
    np.testing.assert_allclose(got["obs0"][:, :5], ref["obs0"][:, :5], rtol=0, atol=ATOL)
    for k, name in enumerate(ref["case_names"]):
        n = int(lengths[k])
        for key, ref_key in [
            ("com", "com"),
            ("heading", "heading"),
            ("com_vel", "com_vel"),
            ("heading_rate", "heading_rate"),
        ]:
            np.testing.assert_allclose(
                got[key][k, :n], ref[ref_key][k, :n], rtol=0, atol=ATOL, err_msg=f"{name}: {key}"
            )
        np.testing.assert_allclose(
            got["observation"][k, :n, :5],
            ref["obs"][k, :n, :5],
            rtol=0,
            atol=ATOL,
            err_msg=f"{name}: observation slots 0-4",
        )
        np.testing.assert_allclose(
            got["reward"][k, :n, 0], ref["reward"][k, :n], rtol=0, atol=ATOL, err_msg=name
        )
        np.testing.assert_array_equal(got["done"][k, :n, 0], ref["done"][k, :n], err_msg=name)
        np.testing.assert_array_equal(got["success"][k, :n, 0], ref["success"][k, :n], err_msg=name)
        # number of steps: the case stops at its first done (or runs all its actions)
        done_at = np.flatnonzero(got["done"][k, :, 0])
        steps = int(done_at[0]) + 1 if done_at.size else ref["n_actions_given"][k]
        assert steps == n, f"{name}: ran {steps} steps, reference {n}"


def test_true_previous_biases_in_observation(reference):
    """Slots 5-6 hold the previous step's biases (the reference repeats the current ones)."""
    got = _run_reference_cases(reference)
    obs = got["observation"]
    np.testing.assert_array_equal(obs[:, 1:, 5:7], obs[:, :-1, 3:5])
    np.testing.assert_array_equal(obs[:, 0, 5:7], 0.0)


def test_numpy_twin_matches_reference(reference):
    """The NumPy baseline of `make bench` is the same model (checked on two cases)."""
    ref = reference
    for k in (1, 5):
        snake = NumpySnake()
        snake.reset(ref["goals"][k])
        for t in range(int(ref["lengths"][k])):
            a = ref["actions"][k, t]
            out = snake.step(np.array([8 * a[0], 8 * a[1], 0.0, 0.0]), -1.0 if a[2] < 0 else 1.0)
            np.testing.assert_allclose(snake.com, ref["com"][k, t], rtol=0, atol=ATOL)
            np.testing.assert_allclose(out["reward"], ref["reward"][k, t], rtol=0, atol=ATOL)
            assert out["n_substeps"] == ref["n_substeps"][k, t]


def test_paper_mode_matches_numpy_twin_with_all_four_channels():
    """Random 4-channel biases (not covered by the reference file) agree with the NumPy twin."""
    gen = torch.Generator().manual_seed(7)
    n_env, steps = 3, 25
    env = SoftSnakeEnv(n_env, dtype=torch.float64, seed=1)
    td = env.reset()
    twins = [NumpySnake() for _ in range(n_env)]
    for i, twin in enumerate(twins):
        twin.reset(td["goal"][i].numpy())
    for _ in range(steps):
        low, high = env.action_spec.space.low, env.action_spec.space.high
        action = low + (high - low) * torch.rand(n_env, 5, generator=gen, dtype=torch.float64)
        td["action"] = action
        td = env.step(td)["next"]
        for i, twin in enumerate(twins):
            a = action[i].numpy()
            out = twin.step(8.0 * a[:4], 1.0 if a[4] >= 0 else -1.0)
            np.testing.assert_allclose(td["com"][i].numpy(), twin.com, rtol=0, atol=ATOL)
            np.testing.assert_allclose(td["heading"][i].item(), twin.heading, rtol=0, atol=ATOL)
            np.testing.assert_allclose(td["reward"][i, 0].item(), out["reward"], rtol=0, atol=ATOL)
