"""One d3rlpy training run on a DiSA-IQL dataset directory (runs in ``.venv-crosscheck``).

    .venv-crosscheck/bin/python benchmarks/d3rlpy_worker.py --dataset data/default/ood \
        --algo iql --seed 0 --steps 20000 --out runs/crosscheck/d3rlpy/ood/iql_seed0

Reads the dataset's memmaps with numpy (nothing from ``disa_iql`` / ``envs`` is imported),
preprocesses them as the project does, trains d3rlpy's BC, IQL, CQL or TD3+BC on one CPU
thread, exports ``<out>/policy.pt`` (TorchScript: observation scaler included, actions in
[-1, 1]) and writes ``<out>/result.json`` last (its presence marks a finished run). The numpy
preprocessing and :func:`hyperparameters` need no d3rlpy, so the project's venv can import
this module to test them.

Preprocessing (identical to the project's):

* actions: ``unit = 2 (a - low) / (high - low) - 1`` clipped to +-(1 - 1e-5).
* ``--observation standardize``: d3rlpy ``StandardObservationScaler(mean, std, eps=0.0)`` with
  ``metadata.json``'s ``obs_mean`` / ``obs_std`` (std clamped to at least 1e-6):
  ``(obs - mean) / std`` (d3rlpy's default ``eps=1e-3`` would divide by ``std + 1e-3``; 0
  makes it exact). Fixed statistics mark the scaler as built, so ``fit`` does not refit it.
  ``raw``: no scaler.
* ``--reward`` (done here in numpy, no d3rlpy reward scaler), ``rmin`` / ``rmax`` from the
  metadata: ``minmax`` ``2 (r - rmin) / (rmax - rmin) - 1``; ``scale`` ``r / (rmax - rmin)``;
  ``authors`` ``(r + 1) / 2``; ``raw`` ``r``.
* ``--time-limit truncation``: ``terminal = next/terminated``, truncated episodes bootstrap
  from their last ``next/observation``; ``terminal``: every episode end (``next/done``) is
  terminal (no bootstrap).

d3rlpy quirk handled here: an ``MDPDataset`` stores observations only; the next observation
of row t is row t+1 of the same episode, and an episode that ends on a timeout (not
terminated) has ``size - 1`` transitions: its last row is dropped (no next observation). To
keep every transition of a truncated episode with its true next observation, one extra row is
appended after it (observation = the last ``next/observation``, action 0, reward 0) and the
timeout flag is set on that extra row; it is never sampled as a transition. Terminated
episodes keep their rows (the last one has ``terminal = 1``; d3rlpy gives it a zero next
observation, which the ``1 - terminal`` mask removes). Episodes are split exactly where
``next/done`` is set, in both modes (checked after building the dataset).

Settings (d3rlpy 2.8.1 field -> meaning, read from its source):

* all: ``batch_size`` 256; encoders ``VectorEncoderFactory([256, 256])`` (ReLU, no norm);
  Adam (d3rlpy's default ``AdamFactory``, no LR schedule); ``d3rlpy.seed(seed)`` seeds
  ``random``, numpy (transition sampling: uniform over transitions) and torch.
* BC: ``BCConfig(policy_type="deterministic", learning_rate=lr)``: tanh(MLP) actor, MSE to
  the dataset's unit actions (the project's BC is a TanhNormal NLL instead).
* IQL: ``actor_learning_rate`` (actor), ``critic_learning_rate`` (one Adam over both Q nets
  and the V net), ``gamma`` 0.99, ``tau`` 0.005 (soft target update of the Q nets each step),
  ``n_critics`` 2 (min over the target Q nets in the V and advantage terms; TD losses summed
  over critics), ``expectile`` 0.7 (V expectile loss), ``weight_temp`` 3.0 (AWR inverse
  temperature: ``exp(3 (Q - V))``), ``max_weight`` 100 (clip of that weight). Actor:
  ``Normal(tanh(mu), exp(logstd))`` with a state-independent log-std in [-5, 2] (the project's
  is a TanhNormal); the exported policy is ``tanh(mu)``.
* CQL: SAC actor (TanhNormal, log-std in [-20, 2]), ``actor_learning_rate``,
  ``critic_learning_rate``, ``temp_learning_rate`` (SAC entropy temperature, learned from
  ``initial_temperature`` 1.0 towards entropy ``-act_dim``); the conservative term is
  ``alpha * conservative_weight * (logsumexp - Q_data - alpha_threshold)``, summed over the
  critics; ``alpha_learning_rate=0.0`` disables the Lagrangian optimiser so
  ``alpha = initial_alpha = 1.0`` stays fixed and the effective weight is
  ``conservative_weight`` = 0.5 (``alpha_threshold`` only shifts the loss by a constant).
  ``n_action_samples`` = uniform, current-policy and next-policy samples per state (each).
  Backup: deterministic (``soft_q_backup=False``: target Q at ``tanh(mu(s'))``, no entropy).
* TD3+BC: ``TD3PlusBCConfig`` with the paper's defaults (``TD3_BC``): deterministic
  ``tanh(MLP)`` actor; ``actor_learning_rate``, ``critic_learning_rate``, ``gamma`` 0.99,
  ``tau`` 0.005, ``n_critics`` 2 (min over the target Q nets); target
  ``tanh(mu'(s')) + clip(0.2 N(0, 1), +-0.5)`` clipped to [-1, 1]
  (``target_smoothing_sigma`` 0.2, ``target_smoothing_clip`` 0.5); actor loss
  ``-lambda mean Q_1(s, pi(s)) + mean (pi(s) - a)^2`` with ``lambda = alpha / mean |Q_1|``
  (detached), ``alpha`` 2.5; the actor and both target nets step every
  ``update_actor_interval`` = 2 critic steps (at steps 0, 2, 4, ...). Its paper standardises
  observations: the study passes ``--observation standardize`` for it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

#: d3rlpy 2.8.1's config class of each algorithm (``d3rlpy.algos.<name>``)
CONFIGS = {"bc": "BCConfig", "iql": "IQLConfig", "cql": "CQLConfig", "td3_bc": "TD3PlusBCConfig"}
ALGOS = tuple(CONFIGS)
#: the encoder fields of each config, each a ``VectorEncoderFactory([256, 256])``
ENCODERS = {
    "bc": ("encoder_factory",),
    "iql": ("actor_encoder_factory", "critic_encoder_factory", "value_encoder_factory"),
    "cql": ("actor_encoder_factory", "critic_encoder_factory"),
    "td3_bc": ("actor_encoder_factory", "critic_encoder_factory"),
}
#: discount and Polyak rate of the critics (the project's defaults)
GAMMA, TAU = 0.99, 0.005
#: TD3+BC's paper defaults (Fujimoto and Gu 2021), the project's ``algo=td3_bc`` ones: alpha,
#: target-policy noise std and clip (units of the [-1, 1] actions), the policy delay
TD3_BC = {
    "alpha": 2.5,
    "target_smoothing_sigma": 0.2,
    "target_smoothing_clip": 0.5,
    "update_actor_interval": 2,
}
OBSERVATION_MODES = ("raw", "standardize")
REWARD_MODES = ("minmax", "scale", "authors", "raw")
TIME_LIMIT_MODES = ("truncation", "terminal")
#: actions are clipped to +-ACTION_CLIP after normalisation (as in the project)
ACTION_CLIP = 1.0 - 1e-5
#: the smallest observation std used for standardisation (as in the project)
MIN_OBS_STD = 1e-6
#: the dataset arrays the worker reads
KEYS = (
    "observation",
    "action",
    "episode",
    "next/observation",
    "next/reward",
    "next/done",
    "next/terminated",
    "next/truncated",
)


def read_dataset(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``metadata.json`` and the arrays of ``KEYS`` (read-only memmaps) of a dataset dir."""
    path = Path(path)
    metadata = json.loads((path / "metadata.json").read_text())
    arrays = {}
    for key in KEYS:
        entry = metadata["arrays"][key]
        arrays[key] = np.memmap(
            path / entry["file"], dtype=entry["dtype"], mode="r", shape=tuple(entry["shape"])
        )
    return metadata, arrays


def unit_actions(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Env actions -> [-ACTION_CLIP, ACTION_CLIP], float32 [N, act_dim]."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    unit = 2.0 * (np.asarray(action, np.float32) - low) / (high - low) - 1.0
    return np.clip(unit, -ACTION_CLIP, ACTION_CLIP).astype(np.float32)


def transform_reward(reward: np.ndarray, mode: str, r_min: float, r_max: float) -> np.ndarray:
    """Raw rewards -> the training rewards of ``mode`` (float32, same shape)."""
    r = np.asarray(reward, np.float32)
    if mode in ("minmax", "scale") and not r_max - r_min > 0:
        raise ValueError(f"reward range [{r_min}, {r_max}] is empty; use --reward raw")
    span = np.float32(r_max - r_min)
    if mode == "minmax":
        out = 2.0 * (r - np.float32(r_min)) / span - 1.0
    elif mode == "scale":
        out = r / span
    elif mode == "authors":
        out = (r + 1.0) / 2.0
    elif mode == "raw":
        out = r
    else:
        raise ValueError(f"unknown reward mode {mode!r}; valid: {', '.join(REWARD_MODES)}")
    return np.asarray(out, np.float32)


def standardize(obs: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """``(obs - mean) / std``: what the exported policy's observation scaler computes."""
    return (np.asarray(obs, np.float32) - np.float32(mean)) / np.float32(std)


def observation_stats(metadata: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's observation mean and std (float32 [obs_dim]; std at least MIN_OBS_STD,
    as in the project, so a constant feature stays finite)."""
    norm = metadata["normalization"]
    std = np.maximum(np.asarray(norm["obs_std"], np.float32), np.float32(MIN_OBS_STD))
    return np.asarray(norm["obs_mean"], np.float32), std


def episode_ends(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Bool [N]: rows that end an episode (``next/done``); checked against ``episode`` ids."""
    done = np.asarray(arrays["next/done"]).reshape(-1).astype(bool)
    episode = np.asarray(arrays["episode"]).reshape(-1)
    change = np.r_[episode[1:] != episode[:-1], True]
    if not np.array_equal(done, change):
        bad = np.flatnonzero(done != change)[:5].tolist()
        raise ValueError(f"next/done disagrees with the episode ids at rows {bad}")
    return done


def build_arrays(
    metadata: dict[str, Any], arrays: dict[str, np.ndarray], reward: str, time_limit: str
) -> dict[str, np.ndarray]:
    """The ``MDPDataset`` inputs: observations, actions (unit), rewards, terminals, timeouts.

    Also returns ``real`` (bool per row: False on the extra rows that close truncated
    episodes), ``episode_lengths`` (transitions per episode, in order).
    """
    if time_limit not in TIME_LIMIT_MODES:
        raise ValueError(f"unknown time limit {time_limit!r}; valid: {TIME_LIMIT_MODES}")
    norm = metadata["normalization"]
    obs = np.asarray(arrays["observation"], np.float32)
    next_obs = np.asarray(arrays["next/observation"], np.float32)
    act = unit_actions(arrays["action"], norm["action_low"], norm["action_high"])
    rew = transform_reward(
        np.asarray(arrays["next/reward"]).reshape(-1, 1),
        reward,
        norm["reward_min"],
        norm["reward_max"],
    )
    done = episode_ends(arrays)
    terminated = np.asarray(arrays["next/terminated"]).reshape(-1).astype(bool)
    starts = np.r_[0, np.flatnonzero(done)[:-1] + 1]
    lengths = np.diff(np.r_[starts, len(done)])
    n = len(done)
    if time_limit == "terminal":
        return {
            "observations": obs,
            "actions": act,
            "rewards": rew,
            "terminals": done.astype(np.float32),
            "timeouts": np.zeros(n, np.float32),
            "real": np.ones(n, bool),
            "episode_lengths": lengths,
        }
    terminals = (terminated & done).astype(np.float32)
    if (terminated & ~done).any():
        raise ValueError("next/terminated is set on a row that does not end an episode")
    # bootstrapped episode ends: one extra row after each, holding its next observation
    boot = np.flatnonzero(done & ~terminated)
    at = boot + 1
    timeouts = np.zeros(n, np.float32)
    return {
        "observations": np.insert(obs, at, next_obs[boot], axis=0),
        "actions": np.insert(act, at, np.zeros((len(boot), act.shape[1]), np.float32), axis=0),
        "rewards": np.insert(rew, at, np.zeros((len(boot), 1), np.float32), axis=0),
        "terminals": np.insert(terminals, at, np.zeros(len(boot), np.float32)),
        "timeouts": np.insert(timeouts, at, np.ones(len(boot), np.float32)),
        "real": np.insert(np.ones(n, bool), at, np.zeros(len(boot), bool)),
        "episode_lengths": lengths,
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="a dataset directory")
    parser.add_argument("--algo", choices=ALGOS, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--steps", type=int, default=20000, help="gradient steps")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--observation", choices=OBSERVATION_MODES, default="raw")
    parser.add_argument("--reward", choices=REWARD_MODES, default="scale")
    parser.add_argument("--time-limit", choices=TIME_LIMIT_MODES, default="truncation")
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--cql-actions", type=int, default=10, help="CQL n_action_samples")
    return parser.parse_args(argv)


def hyperparameters(args: argparse.Namespace) -> dict[str, Any]:
    """The plain fields of ``args.algo``'s d3rlpy 2.8.1 config: everything but its encoders
    and observation scaler (the module docstring says what each means)."""
    lr, batch = args.lr, args.batch_size
    if args.algo == "bc":
        return {"policy_type": "deterministic", "learning_rate": lr, "batch_size": batch}
    critic = {
        "actor_learning_rate": lr,
        "critic_learning_rate": lr,
        "batch_size": batch,
        "gamma": GAMMA,
        "tau": TAU,
        "n_critics": 2,
    }
    if args.algo == "iql":
        return critic | {"expectile": 0.7, "weight_temp": 3.0, "max_weight": 100.0}
    if args.algo == "td3_bc":
        return critic | TD3_BC
    return critic | {
        "temp_learning_rate": lr,
        "alpha_learning_rate": 0.0,
        "conservative_weight": 0.5,
        "n_action_samples": args.cql_actions,
        "initial_alpha": 1.0,
        "initial_temperature": 1.0,
        "soft_q_backup": False,
        "max_q_backup": False,
    }


def make_algo(args: argparse.Namespace, mean: np.ndarray, std: np.ndarray):
    """The d3rlpy algorithm of ``args``: :func:`hyperparameters`, a
    ``VectorEncoderFactory([256, 256])`` in each of its ``ENCODERS`` fields and, with
    ``--observation standardize``, the fixed ``(obs - mean) / std`` scaler."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory
    from d3rlpy.preprocessing import StandardObservationScaler

    scaler = (
        StandardObservationScaler(mean=mean.astype(np.float64), std=std.astype(np.float64), eps=0.0)
        if args.observation == "standardize"
        else None
    )
    encoders = {
        name: VectorEncoderFactory(hidden_units=[256, 256], activation="relu")
        for name in ENCODERS[args.algo]
    }
    config = getattr(d3rlpy.algos, CONFIGS[args.algo])(
        **hyperparameters(args), **encoders, observation_scaler=scaler
    )
    return config.create(device="cpu:0")


def check_episodes(dataset, data: dict[str, np.ndarray]) -> None:
    """The d3rlpy episodes are ours: same count, same transitions per episode."""
    got = np.array([ep.transition_count for ep in dataset.episodes])
    want = data["episode_lengths"]
    if got.shape != want.shape or not np.array_equal(got, want):
        raise RuntimeError(
            f"d3rlpy split the data into {len(got)} episodes ({got.sum()} transitions); "
            f"expected {len(want)} ({want.sum()})"
        )


def train(args: argparse.Namespace) -> dict[str, Any]:
    """Build the dataset, fit, export ``policy.pt`` and write ``result.json``."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    import torch

    torch.set_num_threads(1)
    torch.set_num_interop_threads(1)
    import d3rlpy
    from d3rlpy.logging import NoopAdapterFactory

    t_start = time.perf_counter()
    metadata, arrays = read_dataset(args.dataset)
    data = build_arrays(metadata, arrays, args.reward, args.time_limit)
    mean, std = observation_stats(metadata)
    d3rlpy.seed(args.seed)
    torch.manual_seed(args.seed)
    dataset = d3rlpy.dataset.MDPDataset(
        observations=data["observations"],
        actions=data["actions"],
        rewards=data["rewards"],
        terminals=data["terminals"],
        timeouts=data["timeouts"],
        action_space=d3rlpy.ActionSpace.CONTINUOUS,
        action_size=data["actions"].shape[1],
    )
    check_episodes(dataset, data)
    algo = make_algo(args, mean, std)
    setup_s = time.perf_counter() - t_start

    t0 = time.perf_counter()
    history = algo.fit(
        dataset,
        n_steps=args.steps,
        n_steps_per_epoch=args.steps,
        experiment_name=f"{args.algo}_seed{args.seed}",
        with_timestamp=False,
        logger_adapter=NoopAdapterFactory(),
        show_progress=False,
    )
    fit_s = time.perf_counter() - t0

    args.out.mkdir(parents=True, exist_ok=True)
    tmp = args.out / "policy.tmp.pt"
    algo.save_policy(str(tmp))
    tmp.replace(args.out / "policy.pt")
    losses = {k: float(v) for k, v in history[-1][1].items()} if history else {}
    result = {
        "algo": args.algo,
        "seed": args.seed,
        "steps": args.steps,
        "fit_seconds": fit_s,
        "steps_per_second": args.steps / fit_s,
        "setup_seconds": setup_s,
        "preprocessing": {
            "observation": args.observation,
            "reward": args.reward,
            "time_limit": args.time_limit,
        },
        "settings": {
            "lr": args.lr,
            "batch_size": args.batch_size,
            "cql_actions": args.cql_actions if args.algo == "cql" else None,
        },
        "dataset": str(Path(args.dataset).resolve()),
        "dataset_name": metadata.get("name"),
        "n_transitions": int(data["real"].sum()),
        "n_episodes": len(dataset.episodes),
        "n_bootstrap_rows": int((~data["real"]).sum()),
        "final_losses": losses,
        "d3rlpy_version": d3rlpy.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "d3rlpy_config": json.loads(algo.config.serialize()),
    }
    tmp = args.out / "result.json.tmp"
    tmp.write_text(json.dumps(result, indent=2, default=str))
    tmp.replace(args.out / "result.json")
    return result


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    result = train(args)
    print(
        f"{args.algo} seed {args.seed}: {args.steps} steps in {result['fit_seconds']:.1f} s "
        f"({result['steps_per_second']:.1f} steps/s) -> {args.out}"
    )


if __name__ == "__main__":
    main()
