"""The behaviour run's replay snapshot (D4RL's medium-replay source): which episodes it keeps,
its order, its actions' units, its round trip through memmap storage and its damage checks."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from disa_iql.behavior.config import BehaviorConfig
from disa_iql.behavior.replay import complete_episodes, load_replay, save_replay
from disa_iql.errors import CheckpointError, ConfigError


def _rows(episode: list[int], step: list[int], done: list[bool]) -> TensorDict:
    """Rows as the forward buffer holds them, action in [-1, 1] (row i: action 2i/N - 1)."""
    n = len(episode)
    flag = torch.tensor(done)[:, None]
    return TensorDict(
        {
            "observation": torch.arange(n, dtype=torch.float32)[:, None].expand(n, 11).clone(),
            "action": torch.linspace(-1, 1, n)[:, None].expand(n, 5).clone(),
            "goal": torch.tensor(episode, dtype=torch.float32)[:, None].expand(n, 2).clone(),
            "episode": torch.tensor(episode),
            "step": torch.tensor(step),
            "next": {
                "observation": torch.zeros(n, 11),
                "reward": torch.ones(n, 1),
                "done": flag,
                "terminated": flag,
                "truncated": torch.zeros(n, 1, dtype=torch.bool),
                "success": flag,
            },
        },
        batch_size=[n],
    )


#: two envs interleaved in time order: episode 0 (3 steps) and 1 (2 steps) end, 2 starts
#: after 1 in env B and 3 is still running in env A when the snapshot is taken
EPISODE = [0, 1, 0, 1, 0, 2, 3, 2]
STEP = [0, 0, 1, 1, 2, 0, 0, 1]
DONE = [False, False, False, True, True, False, False, True]


def test_complete_episodes_keeps_ended_ones_contiguous_in_step_order():
    rows = complete_episodes(_rows(EPISODE, STEP, DONE))
    # episode 3 has no done row: dropped; 0, 1, 2 kept, renumbered 0.. by id
    assert rows["episode"].tolist() == [0, 0, 0, 1, 1, 2, 2]
    assert rows["step"].tolist() == [0, 1, 2, 0, 1, 0, 1]
    assert rows["observation"][:, 0].tolist() == [0, 2, 4, 1, 3, 5, 7]
    assert rows["next", "done"][:, 0].tolist() == [False, False, True, False, True, False, True]


def _buffer(rows: TensorDict) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    buffer.extend(rows)
    return buffer


def test_replay_round_trip_through_memmap_with_env_unit_actions(tmp_path):
    rows = _rows(EPISODE, STEP, DONE)
    low, high = torch.tensor([0.0, 0, 0, 0, -2]), torch.tensor([1.0, 1, 1, 1, 2])
    save_replay(tmp_path, _buffer(rows), low, high, {"env_steps": 8})
    loaded, manifest = load_replay(tmp_path)
    assert manifest["env_steps"] == 8
    assert manifest["n_transitions"] == 7 and manifest["n_episodes"] == 3
    expected = complete_episodes(rows)
    unit = expected["action"]
    torch.testing.assert_close(loaded["action"], low + 0.5 * (unit + 1) * (high - low))
    for key in ("observation", "goal", "episode", "step", ("next", "done"), ("next", "success")):
        assert torch.equal(loaded[key], expected[key]), key
    assert loaded["observation"].dtype == torch.float32


def test_a_damaged_or_unfinished_replay_is_refused(tmp_path):
    save_replay(tmp_path, _buffer(_rows(EPISODE, STEP, DONE)), -torch.ones(5), torch.ones(5), {})
    array = tmp_path / "replay" / "step.memmap"
    array.write_bytes(array.read_bytes()[::-1])
    with pytest.raises(CheckpointError, match="do not match the hashes"):
        load_replay(tmp_path)
    (tmp_path / "replay.json").unlink()
    with pytest.raises(CheckpointError, match="replay.json is missing"):
        load_replay(tmp_path)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"medium_band": [0.7, 0.4]}, "need 0 <= low <= high <= 1"),
        ({"medium_band": [0.4, 0.7], "buffer_size": 10, "total_env_steps": 20}, "buffer_size"),
    ],
)
def test_medium_band_config_errors_name_the_key(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        BehaviorConfig(**kwargs)
