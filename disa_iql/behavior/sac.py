"""Online SAC with back-stepping experience replay on the batched soft snake.

The loop, per iteration: act in ``n_envs`` envs (random actions during warm-up, then the
stochastic actor), store the forward transitions, turn every finished episode into
back-stepping transitions (BER buffer), then run ``updates_per_iteration`` SAC updates on
batches mixing both buffers with a BER share that decays linearly to zero.
Actions are stored and learned in the normalised box [-1, 1]^5.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate
from torchrl.objectives.utils import ValueEstimators
from tqdm import tqdm

from disa_iql.behavior.backstep import backstep_transitions
from disa_iql.behavior.checkpoint import save_policy
from disa_iql.behavior.config import BehaviorConfig
from disa_iql.behavior.episodes import EpisodeRecorder
from disa_iql.behavior.replay import save_replay
from disa_iql.evaluate import evaluate_policy
from disa_iql.networks import NetworkConfig, make_actor, make_qvalue
from disa_iql.policy import UnitActionPolicy
from disa_iql.signals import GracefulStop
from envs.action_scaling import action_to_unit, unit_to_action
from envs.factory import make_env
from envs.soft_snake import ACTION_DIMS, OBS_DIMS

TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
)
#: kept in the forward buffer for the replay export, not sampled by SAC (with goal, step, episode)
REPLAY_ONLY_KEYS = (("next", "truncated"), ("next", "success"))


@dataclass
class SACAgent:
    """Actor, twin Q critics, SAC loss, Polyak updater and optimiser."""

    actor: torch.nn.Module
    loss: SACLoss
    target_update: SoftUpdate
    optimizer: torch.optim.Optimizer

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """One gradient step on ``batch``; returns the loss terms."""
        out = self.loss(batch)
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.target_update.step()
        return {k: out[k].item() for k in ("loss_actor", "loss_qvalue", "alpha", "entropy")}


def make_sac_agent(cfg: BehaviorConfig, obs_dim: int, act_dim: int) -> SACAgent:
    net = NetworkConfig(hidden_sizes=tuple(cfg.hidden_sizes), scale_lb=cfg.scale_lb)
    actor = make_actor(obs_dim, act_dim, net)
    qvalue = make_qvalue(obs_dim, act_dim, net)
    unit_box = Bounded(-torch.ones(act_dim), torch.ones(act_dim), (act_dim,))
    loss = SACLoss(
        actor,
        qvalue,
        num_qvalue_nets=2,
        loss_function="l2",
        alpha_init=cfg.alpha_init,
        action_spec=unit_box,
        target_entropy="auto",
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    target_update = SoftUpdate(loss, tau=cfg.tau)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.lr)
    return SACAgent(actor, loss, target_update, optimizer)


def _buffer(size: int) -> TensorDictReplayBuffer:
    return TensorDictReplayBuffer(storage=LazyTensorStorage(size))


def ber_share(cfg: BehaviorConfig, env_steps: int) -> float:
    """Share of a batch drawn from the back-stepping buffer after ``env_steps`` env steps."""
    if not cfg.ber.enabled:
        return 0.0
    return cfg.ber.share_start * max(0.0, 1.0 - env_steps / cfg.ber.decay_env_steps)


def sample_batch(
    forward: TensorDictReplayBuffer, backward: TensorDictReplayBuffer, size: int, share: float
) -> TensorDictBase:
    """A batch of ``size`` transitions, ``round(share * size)`` of them back-stepping ones."""
    n_back = round(share * size) if len(backward) else 0
    parts = [forward.sample(size - n_back).select(*TRANSITION_KEYS)]
    if n_back:
        parts.append(backward.sample(n_back).select(*TRANSITION_KEYS))
    return torch.cat(parts) if len(parts) > 1 else parts[0]


def train_behavior(
    cfg: BehaviorConfig, run_dir: Path, seed: int, logger: Any | None = None
) -> dict[str, Any]:
    """Train; evaluate every ``eval_every_env_steps`` on 500 fixed goals; keep the best actor.

    Writes ``run_dir/best/`` (policy checkpoint), ``run_dir/last/``, with ``cfg.medium_band``
    ``run_dir/medium/`` (actor and replay, :mod:`disa_iql.behavior.replay`), and returns a
    summary.
    ``logger`` is a TorchRL logger (or None); ``log_scalar`` is called at every evaluation.
    """
    from disa_iql.runinfo import MetricsTable

    torch.manual_seed(seed)
    mode = "paper"
    obs_dim, act_dim = OBS_DIMS[mode], ACTION_DIMS[mode]
    env = make_env({"action_mode": mode, "goal_region": "full"}, cfg.n_envs, seed=seed)
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]  # [5]
    agent = make_sac_agent(cfg, obs_dim, act_dim)
    forward, backward = _buffer(cfg.buffer_size), _buffer(cfg.buffer_size)
    recorder = EpisodeRecorder(cfg.n_envs, env.max_steps)
    metrics = MetricsTable(run_dir / "metrics.csv")
    policy = UnitActionPolicy(agent.actor, low, high, deterministic=True)
    meta = {
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "hidden_sizes": list(cfg.hidden_sizes),
        "scale_lb": cfg.scale_lb,
        "env": {"action_mode": mode},
        "seed": seed,
    }

    td = env.reset()
    recorder.start(td)
    slot_episode = torch.arange(cfg.n_envs)  # id of the episode running in each env
    env_steps, grad_steps, next_eval = 0, 0, cfg.eval_every_env_steps
    best, losses, medium_step = -1.0, {}, None
    ber_kept = ber_total = 0
    start = time.perf_counter()
    bar = tqdm(total=cfg.total_env_steps, desc=f"behaviour {cfg.name}", unit="step")
    with GracefulStop() as stop:  # Ctrl-C / SIGTERM: leave the loop after this iteration
        while env_steps < cfg.total_env_steps and not stop.signum:
            with torch.no_grad():
                if env_steps < cfg.warmup_env_steps:
                    unit = 2 * torch.rand(cfg.n_envs, act_dim) - 1
                else:
                    with set_exploration_type(ExplorationType.RANDOM):
                        unit = agent.actor(td.select("observation"))["action"]
                td["action"] = unit_to_action(unit, low, high)
                td, next_root = env.step_and_maybe_reset(td)
                nxt = td["next"]
                step_td = td.select(*TRANSITION_KEYS, *REPLAY_ONLY_KEYS).clone()
                step_td["action"] = unit
                step_td["goal"] = td["goal"].clone()
                step_td["step"] = td["step_count"][:, 0].clone()
                step_td["episode"] = slot_episode.clone()
                forward.extend(step_td)
                for ep in recorder.record(td["action"], nxt):
                    if cfg.ber.enabled:
                        back, _ = backstep_transitions(
                            ep, env.dynamics, cfg.ber.k_filter, cfg.ber.min_start_distance
                        )
                        ber_total += ep.n_steps
                        ber_kept += back.shape[0]
                        if back.shape[0]:
                            back["action"] = action_to_unit(back["action"], low, high)
                            backward.extend(back.select(*TRANSITION_KEYS))
                td = next_root
                done = nxt["done"].reshape(-1)
                if done.any():
                    recorder.start(td, done)
                    first = int(slot_episode.max()) + 1
                    slot_episode[done] = torch.arange(first, first + int(done.sum()))
            env_steps += cfg.n_envs
            bar.update(cfg.n_envs)
            if env_steps >= cfg.warmup_env_steps:
                share = ber_share(cfg, env_steps)
                for _ in range(cfg.updates_per_iteration):
                    losses = agent.update(sample_batch(forward, backward, cfg.batch_size, share))
                    grad_steps += 1
            elapsed_min = (time.perf_counter() - start) / 60
            out_of_time = elapsed_min >= cfg.time_budget_min
            if env_steps >= next_eval or out_of_time or env_steps >= cfg.total_env_steps:
                next_eval += cfg.eval_every_env_steps
                agent.actor.eval()
                result = evaluate_policy(policy, n_goals=cfg.eval_goals)
                agent.actor.train()
                row = {
                    "env_steps": env_steps,
                    "grad_steps": grad_steps,
                    "wall_min": round(elapsed_min, 3),
                    **result.metrics,
                    "ber_share": ber_share(cfg, env_steps),
                    "ber_buffer": len(backward),
                    "ber_kept_fraction": ber_kept / max(ber_total, 1),
                    **losses,
                }
                metrics.append(row)
                if logger is not None:
                    for key, value in row.items():
                        logger.log_scalar(key, float(value), step=env_steps)
                success = result.metrics["success_rate"]
                ckpt_meta = {**meta, "env_steps": env_steps, "metrics": result.metrics}
                save_policy(run_dir / "last", agent.actor, ckpt_meta)
                if success > best:
                    best = success
                    save_policy(run_dir / "best", agent.actor, ckpt_meta)
                band = cfg.medium_band
                if band and medium_step is None and band[0] <= success <= band[1]:
                    medium_step = env_steps
                    save_policy(run_dir / "medium", agent.actor, ckpt_meta)
                    save_replay(run_dir / "medium", forward, low, high, {"env_steps": env_steps})
                bar.set_postfix(success=f"{success:.3f}", best=f"{best:.3f}", grad=grad_steps)
                stop_medium = cfg.stop_at_medium and medium_step is not None
                if success >= cfg.stop_at_success or out_of_time or stop_medium:
                    break
    bar.close()
    return {
        "best_success_rate": best,
        "medium_env_steps": medium_step,
        "env_steps": env_steps,
        "grad_steps": grad_steps,
        "wall_min": (time.perf_counter() - start) / 60,
        "evaluations": metrics.rows,
        "interrupted": stop.signum is not None,
    }
