"""Collect behaviour-policy episodes in batched envs and stream them into a dataset.

Every env slot runs episodes back to back (a finished slot is reset with a fresh goal), so
the batch never waits for its slowest episode. Transitions are buffered until a chunk is
full; whole episodes are then written, numbered in the order they finished, steps in order.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tqdm import tqdm

from disa_iql.data.info import episode_summary
from disa_iql.data.layout import FLOAT_DTYPE
from disa_iql.data.normalize import NormStats, denormalize_action, normalize_action
from disa_iql.data.writer import DatasetWriter
from disa_iql.runinfo import code_version
from disa_iql.signals import GracefulStop
from envs.factory import make_env
from envs.soft_snake import SoftSnakeEnv

Policy = Callable[[TensorDictBase], TensorDictBase]
NEXT_KEYS = ("observation", "reward", "done", "terminated", "truncated", "success")


@dataclass(frozen=True)
class ExplorationNoise:
    """Gaussian noise of std ``std`` plus an ``epsilon`` share of uniform random actions.

    Both act in normalised action units ([-1, 1] per dimension); noisy actions are mapped
    back to env units and clipped to the action spec.
    """

    std: float = 0.1
    epsilon: float = 0.0

    def __post_init__(self) -> None:
        if self.std < 0 or not 0 <= self.epsilon <= 1:
            raise ValueError(f"need std >= 0 and 0 <= epsilon <= 1, got {self}")

    def __call__(
        self, action: torch.Tensor, low: torch.Tensor, high: torch.Tensor, rng: torch.Generator
    ) -> torch.Tensor:
        """Noisy ``action`` [B, act_dim] in env units, within [low, high]."""
        if self.std == 0 and self.epsilon == 0:
            return action
        a = normalize_action(action, low, high, clip=1.0)
        a = a + self.std * torch.randn(a.shape, generator=rng, dtype=a.dtype)
        if self.epsilon > 0:
            uniform = 2 * torch.rand(a.shape, generator=rng, dtype=a.dtype) - 1
            pick = torch.rand(a.shape[0], 1, generator=rng, dtype=a.dtype) < self.epsilon
            a = torch.where(pick, uniform, a)
        return denormalize_action(a, low, high)


def collect(
    env: SoftSnakeEnv,
    policy: Policy,
    n_episodes: int,
    sink: Callable[[TensorDict], None],
    noise: ExplorationNoise | None = None,
    rng: torch.Generator | None = None,
    chunk_transitions: int = 1 << 18,
    progress: bool = True,
    stop: GracefulStop | None = None,
) -> None:
    """Run ``n_episodes`` episodes in ``env``'s B slots and hand them to ``sink`` in chunks.

    A chunk is a TensorDict [n] of whole episodes with the layout's keys, ``episode`` ids
    numbered 0.. in the order episodes finished. Memory stays within about
    ``chunk_transitions + B * max_steps`` rows. ``rng`` drives the exploration noise.
    A signal caught by ``stop`` ends the collection after the current env step with
    ``SystemExit(128 + signal)``.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    noise = noise or ExplorationNoise()
    rng = rng or torch.Generator().manual_seed(0)
    n = env.n_envs
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]
    slot_episode = torch.where(torch.arange(n) < n_episodes, torch.arange(n), -1)
    started, ended, flushed = min(n, n_episodes), 0, 0
    pending: list[TensorDict] = []
    buffered = 0
    bar = tqdm(total=n_episodes, unit="episode", disable=not progress, desc="episodes")
    td = env.reset()
    with torch.no_grad():
        while ended < n_episodes:
            if stop is not None and stop.signum:
                bar.close()
                stop.exit_if_requested("generation stopped, its partial write deleted")
            td = policy(td)
            td.set("action", noise(td.get("action"), low, high, rng))
            nxt = env.step(td).get("next")
            active = slot_episode >= 0
            pending.append(_transition_rows(td, nxt, slot_episode)[active])
            buffered += int(active.sum())
            done = nxt.get("done")[:, 0]
            n_ended = int((done & active).sum())
            ended += n_ended
            bar.update(n_ended)
            if n_ended and (buffered >= chunk_transitions or ended == n_episodes):
                chunk, rest = _split_finished(torch.cat(pending), first_id=flushed)
                sink(chunk)
                flushed = int(chunk.get("episode")[-1]) + 1
                pending, buffered = [rest], len(rest)
            if bool(done.any()):
                free = done.nonzero()[:, 0][: n_episodes - started]
                slot_episode = torch.where(done, -1, slot_episode)
                slot_episode[free] = torch.arange(started, started + len(free))
                started += len(free)
                reset = env.reset(TensorDict({"_reset": done[:, None]}, batch_size=env.batch_size))
                # TorchRL zeroes the entries of the envs that were not reset: merge them back
                td = reset.where(done, nxt.select(*reset.keys()))
            else:
                td = nxt
    bar.close()


def _transition_rows(
    td: TensorDictBase, nxt: TensorDictBase, slot_episode: torch.Tensor
) -> TensorDict:
    """The layout's entries of one env step for all B slots (floats as FLOAT_DTYPE), [B]."""

    def cast(x: torch.Tensor) -> torch.Tensor:
        return x.to(FLOAT_DTYPE) if x.is_floating_point() else x

    return TensorDict(
        {
            "observation": cast(td.get("observation")),
            "action": cast(td.get("action")),
            "goal": cast(td.get("goal")),
            "episode": slot_episode,
            "step": td.get("step_count")[:, 0],
            "next": {key: cast(nxt.get(key)) for key in NEXT_KEYS},
        },
        batch_size=td.batch_size,
    ).cpu()


def _split_finished(rows: TensorDict, first_id: int) -> tuple[TensorDict, TensorDict]:
    """(rows of finished episodes renumbered from ``first_id`` in finishing order, the rest).

    ``rows`` are in time order, so each episode's rows are in step order and its done row
    comes last; a stable sort by finishing rank makes every episode contiguous.
    """
    episode = rows.get("episode")
    finished = episode[rows.get(("next", "done"))[:, 0]]
    rank = torch.full((int(episode.max()) + 1,), -1, dtype=torch.int64)
    rank[finished] = torch.arange(len(finished))
    row_rank = rank[episode]
    keep = row_rank >= 0
    order = torch.sort(row_rank[keep], stable=True).indices
    chunk = rows[keep][order]
    chunk.set("episode", first_id + row_rank[keep][order])
    return chunk, rows[~keep]


def generate_dataset(
    path: str | Path,
    make_policy: Callable[[SoftSnakeEnv], Policy],
    n_episodes: int,
    env_kwargs: dict,
    behavior: dict,
    *,
    num_envs: int = 1024,
    noise: ExplorationNoise | None = None,
    seed: int = 0,
    chunk_transitions: int = 1 << 18,
    overwrite: bool = False,
    progress: bool = True,
    name: str | None = None,
) -> dict:
    """Roll out ``make_policy(env)`` for ``n_episodes`` episodes and write a dataset at ``path``.

    Args:
        path: dataset directory (published atomically; see ``DatasetWriter``).
        make_policy: builds the behaviour policy for the env (reads ``observation`` [B, obs],
            writes ``action`` [B, act] in env units).
        env_kwargs: ``SoftSnakeEnv`` keyword arguments (``goal_region``, ``action_mode``,
            ``max_steps``, ...), recorded in metadata.
        behavior: description of the policy for metadata (kind, checkpoint path, sha256, ...).
        num_envs: batched env slots B. seed: seeds the env goals and the noise; the data is
            reproducible for equal (seed, num_envs, policy, env_kwargs, noise).
        overwrite: replace what is at ``path``, which must be one of our datasets (else
            ``DatasetExistsError``, as without ``overwrite`` when anything is there).
    Returns the metadata written (``metadata.json``).
    """
    noise = noise or ExplorationNoise()
    seeds = torch.randint(2**31 - 1, (2,), generator=torch.Generator().manual_seed(seed))
    env = make_env({}, min(num_envs, n_episodes), seed=int(seeds[0]), **env_kwargs)
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]
    start = time.perf_counter()
    with DatasetWriter(path, overwrite=overwrite) as writer:
        with GracefulStop() as stop:  # Ctrl-C / SIGTERM: leaving the writer deletes the write
            collect(
                env,
                make_policy(env),
                n_episodes,
                writer.write,
                noise=noise,
                rng=torch.Generator().manual_seed(int(seeds[1])),
                chunk_transitions=chunk_transitions,
                progress=progress,
                stop=stop,
            )
        collect_s = time.perf_counter() - start
        data = writer.consolidate()
        stats = NormStats.compute(
            data.get("observation"), data.get(("next", "reward")), low.float(), high.float()
        )
        metadata = {
            "name": name or Path(path).name,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "code_version": code_version(),
            "env": {
                **env_kwargs,
                "action_mode": env.action_mode,
                "goal_region": env.goal_region,
                "radius_range": list(env.radius_range),
                "max_steps": env.max_steps,
            },
            "behavior": behavior,
            "noise": asdict(noise),
            "seed": seed,
            "num_envs": env.n_envs,
            "n_episodes": n_episodes,
            "obs_dim": env.observation_spec["observation"].shape[-1],
            "act_dim": env.action_spec.shape[-1],
            "normalization": stats.to_dict(),
            "summary": episode_summary(data),
            "timing": {"collect_s": collect_s, "transitions_per_s": len(data) / collect_s},
        }
        del data
        writer.publish(metadata)
    metadata["timing"]["total_s"] = time.perf_counter() - start
    return metadata
