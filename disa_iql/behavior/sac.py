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

from disa_iql.behavior import state as state_io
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


def restore_state(
    state: dict[str, Any],
    agent: SACAgent,
    forward: TensorDictReplayBuffer,
    backward: TensorDictReplayBuffer,
    env: Any,
) -> None:
    """Load a saved training state (:func:`disa_iql.behavior.state.load_state`) into a fresh
    agent, empty buffers and the env: weights, target critics, ``log_alpha``, Adam state,
    buffer storages and writers, torch RNG and the env's goal generator."""
    tensors = state["tensors"]
    agent.loss.load_state_dict(tensors["loss"])
    agent.optimizer.load_state_dict(tensors["optimizer"])
    for name, buffer in (("forward", forward), ("backward", backward)):
        state_io.restore_buffer(buffer, state["rows"][name], state["buffers"][name]["writer"])
    torch.set_rng_state(tensors["rng"]["torch"])
    env._rng.set_state(tensors["rng"]["env"])  # the goals go on, they do not start over


def _finished(cfg: BehaviorConfig, success: float, elapsed_min: float, medium: int | None) -> bool:
    """Whether training stops after an evaluation of ``success`` (the stopping rules)."""
    stop_medium = cfg.stop_at_medium and medium is not None
    return success >= cfg.stop_at_success or elapsed_min >= cfg.time_budget_min or stop_medium


def train_behavior(
    cfg: BehaviorConfig,
    run_dir: Path,
    seed: int,
    logger: Any | None = None,
    resume: bool = True,
) -> dict[str, Any]:
    """Train; evaluate every ``eval_every_env_steps`` on 500 fixed goals; keep the best actor.

    Writes ``run_dir/best/`` (policy checkpoint), ``run_dir/last/``, with ``cfg.medium_band``
    ``run_dir/medium/`` (actor and replay, :mod:`disa_iql.behavior.replay`), and at every
    evaluation the training state ``run_dir/state/`` (:mod:`disa_iql.behavior.state`); returns
    a summary. ``logger`` is a TorchRL logger (or None); ``log_scalar`` is called at every
    evaluation.

    With ``resume`` and a ``run_dir/state/`` of the same config (every key but
    :data:`~disa_iql.behavior.state.RESUME_KEYS`), training continues from its last
    evaluation: networks, optimiser, both replay buffers, counters, metric rows (``metrics.csv``
    is rewritten with the state's rows), torch RNG and the env's goal generator. The envs'
    mid-episode states are not saved: the envs are reset, so the episodes that were running
    end there; their transitions stay in the forward buffer for SAC, but without a done row
    they are left out of the replay export (:func:`~disa_iql.behavior.replay.complete_episodes`)
    and the new episodes get ids above every id used before. Files written after the state by
    a killed run (``metrics.csv`` rows, ``best/``, ``last/``, ``medium/``) are rewritten as the
    resumed run reaches them again. A state of another config is a ConfigError; without
    ``resume`` an existing state is removed and training starts from env step 0.
    """
    from disa_iql.runinfo import MetricsTable

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if removed := state_io.remove_stale_temporaries(run_dir):
        print(f"removed {len(removed)} temporary state director(ies) of killed runs in {run_dir}")
    config = state_io.run_config(cfg, seed)
    found = state_io.load_state(run_dir) if resume else None
    if found is not None:
        state_io.check_config(found[0], found[1], config)
    elif not resume and state_io.remove_state(run_dir):
        print(f"resume=false: removed the training state in {run_dir}; training from env step 0")
    torch.manual_seed(seed)
    mode = "paper"
    obs_dim, act_dim = OBS_DIMS[mode], ACTION_DIMS[mode]
    env = make_env({"action_mode": mode, "goal_region": "full"}, cfg.n_envs, seed=seed)
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]  # [5]
    agent = make_sac_agent(cfg, obs_dim, act_dim)
    forward, backward = _buffer(cfg.buffer_size), _buffer(cfg.buffer_size)
    recorder = EpisodeRecorder(cfg.n_envs, env.max_steps)
    policy = UnitActionPolicy(agent.actor, low, high, deterministic=True)
    meta = {
        "obs_dim": obs_dim,
        "act_dim": act_dim,
        "hidden_sizes": list(cfg.hidden_sizes),
        "scale_lb": cfg.scale_lb,
        "env": {"action_mode": mode},
        "seed": seed,
    }

    env_steps, grad_steps, next_eval = 0, 0, cfg.eval_every_env_steps
    best, losses, medium_step, last_success = -1.0, {}, None, None
    ber_kept = ber_total = 0
    wall_before, rows, resumed_from = 0.0, [], None
    slot_episode = torch.arange(cfg.n_envs)  # id of the episode running in each env
    if found is not None:
        state, path = found
        restore_state(state, agent, forward, backward, env)
        env_steps, grad_steps = state["env_steps"], state["grad_steps"]
        next_eval = state["next_eval"]
        best, medium_step, last_success = state["best"], state["medium_step"], state["last_success"]
        ber_kept, ber_total, wall_before = state["ber_kept"], state["ber_total"], state["wall_min"]
        losses, rows, resumed_from = state["losses"], state["metrics"], env_steps
        # the running episodes end with the reset below: new ids above every id used so far
        slot_episode = int(state["tensors"]["slot_episode"].max()) + 1 + torch.arange(cfg.n_envs)
        print(
            f"resuming from {path} at env step {env_steps:,} (gradient step {grad_steps:,}); "
            "the envs are reset"
        )
    metrics = MetricsTable(run_dir / "metrics.csv", rows)
    metrics.write()  # without the rows a killed run wrote after its state

    td = env.reset()
    recorder.start(td)
    start = time.perf_counter() - 60 * wall_before
    finished = last_success is not None and _finished(cfg, last_success, wall_before, medium_step)
    if found is not None and (finished or env_steps >= cfg.total_env_steps):
        print(
            "the resumed run is complete (its total_env_steps, time budget or stopping rule "
            "is reached): nothing to train; raise behavior.total_env_steps or "
            "time_budget_min to continue it"
        )
    bar = tqdm(
        total=cfg.total_env_steps, initial=env_steps, desc=f"behaviour {cfg.name}", unit="step"
    )
    with GracefulStop() as stop:  # Ctrl-C / SIGTERM: leave the loop after this iteration
        while env_steps < cfg.total_env_steps and not stop.signum and not finished:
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
                # the next multiple of eval_every_env_steps (after an evaluation at the end of
                # the budget too: a resumed run with a larger budget keeps the schedule)
                next_eval = (env_steps // cfg.eval_every_env_steps + 1) * cfg.eval_every_env_steps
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
                last_success = success
                tensors = {
                    "loss": agent.loss.state_dict(),
                    "optimizer": agent.optimizer.state_dict(),
                    "rng": {"torch": torch.get_rng_state(), "env": env._rng.get_state()},
                    "slot_episode": slot_episode,
                }
                info = {
                    "env_steps": env_steps,
                    "grad_steps": grad_steps,
                    "next_eval": next_eval,
                    "best": best,
                    "last_success": success,
                    "medium_step": medium_step,
                    "ber_kept": ber_kept,
                    "ber_total": ber_total,
                    "wall_min": (time.perf_counter() - start) / 60,  # evaluation included
                    "losses": losses,
                    "metrics": metrics.rows,
                    "config": config,
                }
                state_io.save_state(
                    run_dir, tensors, {"forward": forward, "backward": backward}, info
                )
                if _finished(cfg, success, elapsed_min, medium_step):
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
        "resumed_from_env_steps": resumed_from,
    }
