"""Dataset qualities (D4RL's expert, medium, medium-replay, medium-expert; conf/quality/).

The medium checkpoint is a freshly initialised actor saved with ``save_policy`` and its replay
is synthetic (episodes of known goals, two env slots interleaved, saved with ``save_replay``);
the expert part is the shipped checkpoint. Sizes are tiny (a few episodes of 8 steps).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from cli_helpers import run_cli
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from disa_iql.behavior.checkpoint import checkpoint_sha256, load_behavior_policy, save_policy
from disa_iql.behavior.replay import load_replay, save_replay
from disa_iql.data import open_dataset
from disa_iql.data.app import CONFIG_DIR, run
from disa_iql.data.quality import QUALITIES, episodes_in_region
from disa_iql.errors import ConfigError
from disa_iql.networks import NetworkConfig, make_actor
from envs.factory import action_bounds

REPO = Path(__file__).resolve().parents[1]
IN_PROCESS_RUN = True  # run_cli: the command in this process
EXPERT = REPO / "checkpoints" / "behavior"
TINY = ["dataset.max_steps=8", "num_envs=4", "progress=false"]
#: the synthetic replay's episodes: goal (m), length, success; left, right, left, right, left
#: but outside the annulus (r = 0.9 m), left and in the quarter
REPLAY_EPISODES = [
    ((-0.5, 0.1), 3, True),
    ((0.5, 0.0), 4, False),
    ((-0.4, -0.3), 5, True),
    ((0.3, 0.4), 3, True),
    ((-0.9, 0.0), 4, False),
    ((-0.3, 0.4), 6, False),
]
MEDIUM_META = {"env_steps": 40_000, "metrics": {"success_rate": 0.55}}
#: metadata.json's entries before qualities existed
EXPERT_KEYS = {
    "format",
    "format_version",
    "name",
    "created",
    "code_version",
    "env",
    "behavior",
    "noise",
    "seed",
    "num_envs",
    "n_episodes",
    "obs_dim",
    "act_dim",
    "normalization",
    "summary",
    "timing",
    "n_transitions",
    "arrays",
    "complete",
}


def _episode_rows(goal: tuple[float, float], length: int, success: bool, gen) -> TensorDict:
    """One synthetic episode [length] as SAC's forward buffer holds it (actions in [-1, 1])."""
    obs = torch.randn(length + 1, 11, generator=gen)
    last = torch.arange(length) == length - 1
    reward = -0.02 * torch.rand(length, 1, generator=gen) + (last & success)[:, None].float()
    return TensorDict(
        {
            "observation": obs[:-1],
            "action": 2 * torch.rand(length, 5, generator=gen) - 1,
            "goal": torch.tensor(goal).expand(length, 2).clone(),
            "step": torch.arange(length),
            "episode": torch.full((length,), -1),
            "next": {
                "observation": obs[1:],
                "reward": reward,
                "done": last[:, None],
                "terminated": (last & success)[:, None],
                "truncated": (last & (not success))[:, None],
                "success": (last & success)[:, None],
            },
        },
        batch_size=[length],
    )


def _interleaved(episodes: list[TensorDict]) -> TensorDict:
    """The episodes run in two env slots (even ones in slot 0, odd in slot 1), one row per
    slot per env step, ids in order of start, and a last unfinished episode in slot 0."""
    slots = [[e for i, e in enumerate(episodes) if i % 2 == s] for s in (0, 1)]
    rows, next_id = [], 0
    queues = [list(q) for q in slots]
    current: list[tuple[int, TensorDict, int] | None] = [None, None]
    while any(queues) or any(current):
        for s in (0, 1):
            if current[s] is None and queues[s]:
                current[s] = (next_id, queues[s].pop(0), 0)
                next_id += 1
            if current[s] is None:
                continue
            eid, ep, i = current[s]
            row = ep[i : i + 1].clone()
            row.set("episode", torch.tensor([eid]))
            rows.append(row)
            current[s] = (eid, ep, i + 1) if i + 1 < len(ep) else None
    unfinished = episodes[0][:2].clone()
    unfinished.set("episode", torch.full((2,), next_id))
    unfinished.get("next").set("done", torch.zeros(2, 1, dtype=torch.bool))
    return torch.cat([*rows, unfinished])


@pytest.fixture(scope="module")
def medium_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A medium checkpoint (fresh actor) with its replay of :data:`REPLAY_EPISODES`."""
    directory = tmp_path_factory.mktemp("behavior") / "medium"
    torch.manual_seed(0)
    net = NetworkConfig(hidden_sizes=(32, 32))
    meta = {
        "obs_dim": 11,
        "act_dim": 5,
        "hidden_sizes": [32, 32],
        "scale_lb": net.scale_lb,
        "env": {"action_mode": "paper"},
        "seed": 0,
        **MEDIUM_META,
    }
    save_policy(directory, make_actor(11, 5, net), meta)
    gen = torch.Generator().manual_seed(0)
    episodes = [_episode_rows(g, n, s, gen) for g, n, s in REPLAY_EPISODES]
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(200))
    buffer.extend(_interleaved(episodes))
    save_replay(directory, buffer, *action_bounds("paper"), {"env_steps": 40_000})
    return directory


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="datasets", overrides=list(overrides))


def _generate(out: Path, medium: Path, *overrides: str) -> dict:
    return run(_compose(*TINY, f"out_dir={out}", f"medium.checkpoint={medium}", *overrides))


@pytest.fixture(scope="module")
def datasets(medium_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ood`` (expert, the default), ``ood-medium``, ``ood-medium-expert`` (4 episodes each)
    and ``ood-medium-replay`` in one directory."""
    out = tmp_path_factory.mktemp("data")
    run(_compose(*TINY, f"out_dir={out}", "dataset=ood", "dataset.n_episodes=4"))
    for quality in ("medium", "medium_expert", "medium_replay"):
        _generate(out, medium_dir, "dataset=ood", "dataset.n_episodes=4", f"quality={quality}")
    return out


def _recount(data: TensorDict) -> dict:
    """Episodes, transitions, success rate and return statistics, counted episode by episode."""
    episode = data["episode"].tolist()
    reward = data["next", "reward"][:, 0].double().tolist()
    done = data["next", "done"][:, 0].tolist()
    success = data["next", "success"][:, 0].tolist()
    returns: dict[int, float] = {}
    reached = []
    for e, r, d, s in zip(episode, reward, done, success, strict=True):
        returns[e] = returns.get(e, 0.0) + r
        if d:
            reached.append(s)
    values = list(returns.values())
    mean = sum(values) / len(values)
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
    return {
        "n_episodes": len(values),
        "n_transitions": len(episode),
        "success_rate": sum(reached) / len(reached),
        "return_mean": mean,
        "return_std": std,
        "return_min": min(values),
        "return_max": max(values),
    }


def _assert_statistics(ds) -> None:
    """The metadata's summary and each part's summary equal a recount of the stored arrays."""
    meta, data = ds.metadata, ds.data
    for key, value in _recount(data).items():
        assert meta["summary"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    first = 0
    for part in meta["quality"]["parts"]:
        rows = (data["episode"] >= first) & (data["episode"] < first + part["n_episodes"])
        for key, value in _recount(data[rows]).items():
            assert part["summary"][key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        first += part["n_episodes"]
    assert first == meta["n_episodes"]


def _goals(ds) -> list[tuple[float, float]]:
    last = ds.data["next", "done"][:, 0]
    return [tuple(round(x, 6) for x in g) for g in ds.data["goal"][last].tolist()]


def _in_left_annulus(goal: tuple[float, float]) -> bool:
    return goal[0] < 0 and 0.3 <= math.hypot(*goal) <= 0.8


def test_expert_default_is_unchanged(datasets):
    cfg = _compose()
    assert cfg.quality.name == "expert" and cfg.behavior.checkpoint == "checkpoints/behavior"
    assert cfg.noise.std == 0.1 and cfg.noise.epsilon == 0.0
    ds = open_dataset(datasets / "ood")
    meta = ds.metadata
    assert meta["name"] == "ood" and set(meta) == EXPERT_KEYS | {"quality"}
    assert meta["behavior"]["kind"] == "checkpoint"
    assert meta["behavior"]["sha256"] == checkpoint_sha256(EXPERT)
    assert meta["noise"] == {"std": 0.1, "epsilon": 0.0}
    quality = meta["quality"]
    assert quality["name"] == "expert" and quality["n_episodes_requested"] == 4
    (part,) = quality["parts"]
    assert part["deterministic"] and part["noise"] == meta["noise"]
    assert part["sha256"] == meta["behavior"]["sha256"] and part["env_steps"] == 160_000
    assert part["success_rate"] == pytest.approx(0.988, abs=1e-3)
    assert part["summary"] == meta["summary"]
    _assert_statistics(ds)


def test_medium_replay_keeps_every_episode_in_the_region(medium_dir, tmp_path, capsys):
    # the CLI in this process (cli_helpers.run_module), as `python -m disa_iql.data generate`
    args = [
        "generate",
        "dataset=ood",
        "quality=medium_replay",
        f"medium.checkpoint={medium_dir}",
        "progress=false",
        f"out_dir={tmp_path / 'data'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    result = run_cli(IN_PROCESS_RUN, "disa_iql.data", args, capsys, cwd=REPO)
    assert result.code == 0, result.err[-2000:]
    path = tmp_path / "data" / "ood-medium-replay"
    assert f"written to      {path}" in result.out and "quality         medium-replay" in result.out
    ds = open_dataset(path)
    expected = [g for g, _, _ in REPLAY_EPISODES if _in_left_annulus(g)]
    assert _goals(ds) == expected  # only in-region goals, all of them, in the replay's order
    assert ds.data["episode"].unique().tolist() == list(range(len(expected)))
    rows, manifest = load_replay(medium_dir)  # the stored rows are the replay's, unchanged
    first = {tuple(round(x, 6) for x in g) for g in expected}
    kept = torch.tensor([tuple(round(x, 6) for x in g) in first for g in rows["goal"].tolist()])
    assert torch.equal(ds.data["action"], rows["action"][kept])
    assert torch.equal(ds.data["next", "reward"], rows["next", "reward"][kept])
    meta = ds.metadata
    quality = meta["quality"]
    assert quality["name"] == "medium-replay" and quality["n_episodes_requested"] is None
    assert "dataset.n_episodes is ignored" in quality["note"]
    (part,) = quality["parts"]
    assert part["episodes_kept"] == len(expected) == meta["n_episodes"]
    assert part["episodes_total"] == len(REPLAY_EPISODES) and part["episodes_incomplete"] == 0
    assert part["replay_env_steps"] == manifest["env_steps"] == 40_000
    assert part["checkpoint"]["sha256"] == checkpoint_sha256(medium_dir)
    assert part["checkpoint"]["env_steps"] == 40_000
    assert part["checkpoint"]["success_rate"] == 0.55
    assert meta["behavior"]["kind"] == "replay" and meta["noise"] == {"std": None, "epsilon": None}
    assert meta["env"]["goal_region"] == "left" and meta["num_envs"] is None
    _assert_statistics(ds)
    # another region, straight through run(cfg): the quarter keeps two of the left goals
    _generate(tmp_path / "data", medium_dir, "dataset=quarter", "quality=medium_replay")
    quarter = open_dataset(tmp_path / "data" / "quarter-medium-replay")
    assert _goals(quarter) == [(-0.5, 0.1), (-0.3, 0.4)]


def test_medium_rollouts_sample_the_policy(datasets, medium_dir, tmp_path):
    ds = open_dataset(datasets / "ood-medium")
    meta = ds.metadata
    assert meta["name"] == "ood-medium" and meta["noise"] == {"std": 0.0, "epsilon": 0.0}
    assert meta["behavior"]["sha256"] == checkpoint_sha256(medium_dir)
    (part,) = meta["quality"]["parts"]
    assert part["name"] == "medium" and part["deterministic"] is False
    assert part["env_steps"] == 40_000 and part["success_rate"] == 0.55
    assert (ds.data["goal"][:, 0] < 0).all()
    _assert_statistics(ds)
    # not the deterministic action: sampled from the TanhNormal head
    policy, _ = load_behavior_policy(medium_dir, deterministic=True)
    mean_action = policy(ds.data.select("observation").to_tensordict())["action"]
    assert (mean_action - ds.data["action"]).abs().max() > 0.05
    # another seed samples other actions; the same seed the same ones
    overrides = ("dataset=ood", "dataset.n_episodes=4", "quality=medium")
    _generate(tmp_path / "seed1", medium_dir, *overrides, "seed=1")
    _generate(tmp_path / "seed0", medium_dir, *overrides, "seed=0")
    other = open_dataset(tmp_path / "seed1" / "ood-medium").data["action"]
    again = open_dataset(tmp_path / "seed0" / "ood-medium").data["action"]
    assert torch.equal(again, ds.data["action"])
    n = min(len(other), len(ds.data))
    assert not torch.allclose(other[:n], ds.data["action"][:n])


def test_medium_expert_is_half_medium_then_half_expert(datasets, medium_dir):
    assert QUALITIES["medium-expert"].episode_counts(5) == [2, 3]
    assert QUALITIES["medium-expert"].episode_counts(4) == [2, 2]
    ds = open_dataset(datasets / "ood-medium-expert")  # validates ids 0.. contiguous, in order
    meta = ds.metadata
    medium, expert = meta["quality"]["parts"]
    assert (medium["name"], expert["name"]) == ("medium", "expert")
    assert medium["n_episodes"] == expert["n_episodes"] == 2 and meta["n_episodes"] == 4
    assert ds.data["episode"].unique().tolist() == [0, 1, 2, 3]
    assert medium["sha256"] == checkpoint_sha256(medium_dir) and not medium["deterministic"]
    assert medium["noise"] == {"std": 0.0, "epsilon": 0.0}
    assert expert["sha256"] == checkpoint_sha256(EXPERT) and expert["deterministic"]
    assert expert["noise"] == {"std": 0.1, "epsilon": 0.0}
    assert meta["behavior"]["kind"] == "mix" and meta["noise"] == {"std": None, "epsilon": None}
    assert meta["name"] == "ood-medium-expert" and meta["quality"]["name"] == "medium-expert"
    _assert_statistics(ds)


def test_quality_errors_are_one_line(medium_dir, tmp_path, capsys):
    medium = f"medium.checkpoint={medium_dir}"

    def error(*overrides: str) -> str:
        with pytest.raises(ConfigError) as info:
            run(_compose(*TINY, f"out_dir={tmp_path}", "dataset=ood", *overrides))
        assert "\n" not in str(info.value)
        return str(info.value)

    assert "quality.name='typo': unknown dataset quality" in error("quality.name=typo")
    missing = error("quality=medium", f"medium.checkpoint={tmp_path / 'nope'}")
    assert missing.startswith("medium.checkpoint=") and "no medium behaviour checkpoint" in missing
    assert "behavior=sac_ber_medium" in missing
    no_replay = tmp_path / "no_replay"
    no_replay.mkdir()
    for name in ("policy.pt", "policy.json"):
        (no_replay / name).write_bytes((medium_dir / name).read_bytes())
    message = error("quality=medium_replay", f"medium.checkpoint={no_replay}")
    assert "no behaviour replay" in message and "replay.json" in message
    message = error("quality=medium_replay", medium, "+dataset.radius_range=[0.1,0.2]")
    assert message.startswith("dataset.goal_region='left'") and "none of the 6 episodes" in message
    message = error("quality=medium_expert", medium, "dataset.n_episodes=1")
    assert message.startswith("dataset.n_episodes=1")
    assert not any(tmp_path.glob("ood*"))
    # an unknown quality=<option> composes to no quality node: one line from the CLI
    args = ["generate", "quality=typo", f"out_dir={tmp_path}", f"hydra.run.dir={tmp_path / 'r'}"]
    result = run_cli(IN_PROCESS_RUN, "disa_iql.data", args, capsys, cwd=REPO)
    assert result.code == 2
    assert result.err.strip().splitlines() == [
        "error: quality=typo: no such dataset quality (conf/quality/); choose "
        "quality=expert|medium|medium_replay|medium_expert"
    ]


def test_info_compares_qualities(datasets, tmp_path, capsys):
    names = ["ood", "ood-medium", "ood-medium-replay", "ood-medium-expert"]
    out = tmp_path / "returns.png"
    args = ["info", *(str(datasets / n) for n in names), "--out", str(out), "--no-checksums"]
    result = run_cli(IN_PROCESS_RUN, "disa_iql.data", args, capsys, cwd=tmp_path)
    assert result.code == 0, result.err[-2000:]
    lines = result.out.splitlines()
    assert lines[0].split() == [
        "name",
        "quality",
        "episodes",
        "transitions",
        "success",
        "return",
        "mean",
        "std",
        "min",
        "max",
    ]
    rows = {line.split()[0]: line.split() for line in lines[2:6]}
    assert set(rows) == set(names)
    for name in names:
        meta = open_dataset(datasets / name, checksums=False).metadata
        row = rows[name]
        assert row[1] == meta["quality"]["name"] and int(row[2]) == meta["n_episodes"]
        assert int(row[3]) == meta["n_transitions"]
        assert float(row[4]) == pytest.approx(meta["summary"]["success_rate"], abs=1e-3)
        assert float(row[5]) == pytest.approx(meta["summary"]["return_mean"], abs=0.01)
        assert (tmp_path / "outputs" / "data" / f"{name}_goals.png").is_file()
    assert out.stat().st_size > 1000 and f"returns figure   {out}" in result.out
    # the default figure lies beside the first dataset; one dataset: the report of before
    result = run_cli(IN_PROCESS_RUN, "disa_iql.data", args[:3], capsys, cwd=tmp_path)
    assert result.code == 0 and (datasets / "ood_returns.png").stat().st_size > 1000
    result = run_cli(
        IN_PROCESS_RUN, "disa_iql.data", ["info", str(datasets / "ood")], capsys, cwd=tmp_path
    )
    assert (
        result.code == 0 and "success rate" in result.out and "quality         expert" in result.out
    )


def test_region_filter_drops_broken_episodes():
    gen = torch.Generator().manual_seed(1)
    episodes = [_episode_rows(g, n, s, gen) for g, n, s in REPLAY_EPISODES[:3]]
    for i, ep in enumerate(episodes):
        ep.set("episode", torch.full((len(ep),), i))
    broken = episodes[2][1:]  # its first step was overwritten (a full replay buffer)
    kept, counts = episodes_in_region(torch.cat([*episodes[:2], broken]), "left", (0.3, 0.8))
    assert counts == {
        "episodes_total": 2,
        "episodes_kept": 1,
        "episodes_incomplete": 1,
        "transitions_kept": len(episodes[0]),
    }
    assert torch.equal(kept["observation"], episodes[0]["observation"])
    assert kept["episode"].tolist() == [0] * len(episodes[0])
