"""Collect behaviour-policy episodes in batched envs and stream them into a dataset.

Every env slot runs episodes back to back (a finished slot is reset with a fresh goal), so
the batch never waits for its slowest episode. Transitions are buffered until a chunk is
full; whole episodes are then written, numbered in the order they finished, steps in order.

A dataset is written from one or more :class:`Part` s in turn (a rollout of a policy, or
episodes already in memory such as a behaviour run's replay; ``disa_iql.data.quality`` picks
them), all through :func:`write_dataset`: one writer, one metadata record, episode ids
continuing from part to part.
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
#: receives chunks of whole episodes (TensorDict [n], the layout's keys)
Sink = Callable[[TensorDict], None]
NEXT_KEYS = ("observation", "reward", "done", "terminated", "truncated", "success")
#: ``metadata["behavior"]`` of a dataset of several parts (each part's is in ``quality.parts``)
MIX_BEHAVIOR = {"kind": "mix", "path": None, "sha256": None}
#: ``metadata["noise"]`` where no noise applies or the parts' differ (see ``quality.parts``)
NO_NOISE = {"std": None, "epsilon": None}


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
    sink: Sink,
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


@dataclass
class WriteContext:
    """What the parts of one dataset share while they are written.

    ``env``: the batched env every rollout runs in (B slots, seeded once per dataset);
    ``noise_rng``: drives the exploration noise; ``seeds``: one draw per rollout seeds torch's
    global generator for it (a sampling policy draws from it; restored afterwards).
    """

    env: SoftSnakeEnv
    noise_rng: torch.Generator
    seeds: torch.Generator
    chunk_transitions: int
    progress: bool
    stop: GracefulStop


@dataclass(frozen=True)
class Part:
    """One source of a dataset's episodes; a dataset is one or more parts written in turn.

    ``write(ctx, sink)`` hands the part's whole episodes to ``sink`` in chunks (TensorDict
    [n], the layout's keys, floats FLOAT_DTYPE, actions in env units, episode ids 0.. within
    the part, contiguous and in order). ``n_episodes``: how many a rollout runs (``None``:
    the source decides, e.g. a replay). ``env_kwargs``: the env settings the source fixes
    (``action_mode``, ...). ``behavior`` / ``noise``: the metadata entries of a dataset of this
    part alone; ``source``: its record in ``metadata["quality"]["parts"]``.
    """

    name: str
    write: Callable[[WriteContext, Sink], None]
    n_episodes: int | None
    env_kwargs: dict
    behavior: dict
    noise: dict
    source: dict


def source_identity(behavior: dict) -> dict:
    """A behaviour description's identity for ``quality.parts``: kind, path, weights sha256,
    and for a checkpoint its training ``env_steps`` and measured ``success_rate``."""
    meta = behavior.get("checkpoint_metadata") or {}
    return {
        "kind": behavior.get("kind"),
        "path": behavior.get("path"),
        "sha256": behavior.get("sha256"),
        "env_steps": meta.get("env_steps"),
        "success_rate": (meta.get("metrics") or {}).get("success_rate"),
    }


def rollout_part(
    name: str,
    make_policy: Callable[[SoftSnakeEnv], Policy],
    n_episodes: int,
    behavior: dict,
    env_kwargs: dict,
    noise: ExplorationNoise | None = None,
    source: dict | None = None,
) -> Part:
    """``n_episodes`` episodes of ``make_policy(env)`` (plus ``noise``) in the dataset's env.

    ``source`` entries are added to :func:`source_identity` of ``behavior`` in the part's
    metadata record (e.g. ``deterministic``).
    """
    noise = noise or ExplorationNoise()

    def write(ctx: WriteContext, sink: Sink) -> None:
        seed = int(torch.randint(2**31 - 1, (1,), generator=ctx.seeds))
        with torch.random.fork_rng(devices=[]):  # a sampling policy draws from torch's generator
            torch.manual_seed(seed)
            collect(
                ctx.env,
                make_policy(ctx.env),
                n_episodes,
                sink,
                noise=noise,
                rng=ctx.noise_rng,
                chunk_transitions=ctx.chunk_transitions,
                progress=ctx.progress,
                stop=ctx.stop,
            )

    record = {**source_identity(behavior), **(source or {}), "noise": asdict(noise)}
    return Part(name, write, n_episodes, env_kwargs, behavior, asdict(noise), record)


def rows_part(
    name: str, rows: TensorDictBase, behavior: dict, env_kwargs: dict, source: dict
) -> Part:
    """Episodes already in memory: ``rows`` [N] in the layout's keys, whole episodes,
    contiguous, ids 0.. in order (e.g. a behaviour run's replay filtered to a goal region)."""

    def write(ctx: WriteContext, sink: Sink) -> None:
        ctx.stop.exit_if_requested("generation stopped, its partial write deleted")
        sink(rows)

    # no noise added: the actions as they were taken
    return Part(name, write, None, env_kwargs, behavior, NO_NOISE, {**source, "noise": NO_NOISE})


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
    """Roll out ``make_policy(env)`` for ``n_episodes`` episodes and write a dataset at ``path``
    (quality ``expert``: one rollout part; :func:`write_dataset` does the work).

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
    part = rollout_part("expert", make_policy, n_episodes, behavior, {}, noise)
    return write_dataset(
        path,
        [part],
        env_kwargs,
        {"name": "expert", "n_episodes_requested": n_episodes},
        num_envs=num_envs,
        seed=seed,
        chunk_transitions=chunk_transitions,
        overwrite=overwrite,
        progress=progress,
        name=name,
    )


def write_dataset(
    path: str | Path,
    parts: list[Part],
    env_kwargs: dict,
    quality: dict,
    *,
    num_envs: int = 1024,
    seed: int = 0,
    chunk_transitions: int = 1 << 18,
    overwrite: bool = False,
    progress: bool = True,
    name: str | None = None,
) -> dict:
    """Write ``parts`` in turn into one dataset at ``path``; returns its metadata.

    Episode ids continue from part to part (0.. over the dataset). The env (``env_kwargs``,
    ``min(num_envs, rollout episodes)`` slots) is made once and shared by the rollouts;
    ``seed`` seeds its goals, the noise and the sampling of stochastic policies, so the data
    are reproducible for equal arguments. ``metadata["quality"]`` is ``quality`` plus
    ``parts``: each part's ``source`` record with its ``n_episodes`` and ``summary``
    (``episode_summary`` of its rows). ``behavior`` and ``noise`` are the part's own for one
    part, ``{"kind": "mix", ...}`` and the common noise (else ``None`` s) for several.
    Interrupts (Ctrl-C, SIGTERM) and errors leave nothing at ``path`` (``DatasetWriter``).
    """
    if not parts:
        raise ValueError("a dataset needs at least one part")
    gen = torch.Generator().manual_seed(seed)
    seeds = torch.randint(2**31 - 1, (2,), generator=gen)  # env goals, noise; then policies
    n_rollout = sum(p.n_episodes or 0 for p in parts)
    env = make_env({}, max(1, min(num_envs, n_rollout)), seed=int(seeds[0]), **env_kwargs)
    low, high = env.action_spec.space.low[0], env.action_spec.space.high[0]
    start = time.perf_counter()
    spans: list[tuple[int, int]] = []
    with DatasetWriter(path, overwrite=overwrite) as writer:
        with GracefulStop() as stop:  # Ctrl-C / SIGTERM: leaving the writer deletes the write
            ctx = WriteContext(
                env,
                torch.Generator().manual_seed(int(seeds[1])),
                gen,
                chunk_transitions,
                progress,
                stop,
            )
            n_written = 0
            for part in parts:
                first_row, offset = writer.n_transitions, n_written

                def sink(chunk: TensorDict, offset: int = offset) -> None:
                    nonlocal n_written
                    if offset:  # a copy: the part's own ids stay as it wrote them
                        chunk = chunk.clone(False).set("episode", chunk.get("episode") + offset)
                    writer.write(chunk)
                    n_written += int(chunk.get(("next", "done")).sum())

                part.write(ctx, sink)
                spans.append((first_row, writer.n_transitions))
        collect_s = time.perf_counter() - start
        data = writer.consolidate()
        stats = NormStats.compute(
            data.get("observation"), data.get(("next", "reward")), low.float(), high.float()
        )
        records = []
        for part, (a, b) in zip(parts, spans, strict=True):
            summary = episode_summary(data[a:b])
            records.append(
                {
                    "name": part.name,
                    **part.source,
                    "n_episodes": summary["n_episodes"],
                    "summary": summary,
                }
            )
        noises = [p.noise for p in parts]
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
            "behavior": parts[0].behavior if len(parts) == 1 else MIX_BEHAVIOR,
            "noise": noises[0] if noises.count(noises[0]) == len(noises) else NO_NOISE,
            "seed": seed,
            "num_envs": env.n_envs if n_rollout else None,
            "n_episodes": n_written,
            "obs_dim": env.observation_spec["observation"].shape[-1],
            "act_dim": env.action_spec.shape[-1],
            "normalization": stats.to_dict(),
            "quality": {**quality, "parts": records},
            "summary": episode_summary(data),
            "timing": {"collect_s": collect_s, "transitions_per_s": len(data) / collect_s},
        }
        del data
        writer.publish(metadata)
    metadata["timing"]["total_s"] = time.perf_counter() - start
    return metadata
