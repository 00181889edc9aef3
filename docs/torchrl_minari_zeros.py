"""TorchRL 0.14.1's ``MinariExperienceReplay`` returns zeros for every local Minari dataset.

Minimal reproduction with minari, gymnasium and torchrl only (no network, no project code):
a 3-episode Pendulum-v1 dataset made with ``minari.create_dataset_from_buffers`` in a
temporary directory, read back by ``minari.load_dataset`` (true values) and by
``MinariExperienceReplay(..., download=False, load_from_local_minari=True)`` (zeros).

Cause: ``torchrl/data/datasets/minari_data.py``, line 470 in 0.14.1,
``td_data = td_data.memmap_like(self.data_path_root)``. ``_download_and_preproc`` fills the
in-memory ``td_data`` episode by episode, then replaces it by ``memmap_like``, which makes
memory-mapped files of the same shapes and dtypes *without the contents* (zeros); the
buffer and every later load (``TensorDict.load_memmap``) read those. With ``memmap`` (which
copies) in its place, the same call returns the true values; this script checks both.

Run: ``python docs/torchrl_minari_zeros.py``; exit status 1 while the bug is there, 0 once
TorchRL returns the true values.
"""

from __future__ import annotations

import logging
import os
import tempfile
import warnings
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import torch
import torchrl
from minari.data_collector import EpisodeBuffer
from tensordict import TensorDict
from torchrl.data.datasets.minari_data import MinariExperienceReplay

DATASET_ID = "local/pendulum-v0"


def episodes(n: int = 3, steps: int = 10) -> list[EpisodeBuffer]:
    """``n`` Pendulum-v1 episodes of random actions, truncated after ``steps`` steps."""
    env = gym.make("Pendulum-v1", max_episode_steps=steps)
    env.action_space.seed(0)
    out = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        o, a, r, term, trunc = [obs], [], [], [], []
        done = False
        while not done:
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            o.append(obs), a.append(action), r.append(reward)
            term.append(terminated), trunc.append(truncated)
            done = terminated or truncated
        out.append(
            EpisodeBuffer(
                id=seed,
                observations=np.array(o),
                actions=np.array(a),
                rewards=np.array(r),
                terminations=np.array(term),
                truncations=np.array(trunc),
            )
        )
    return out


def torchrl_observations(tmp: Path, name: str) -> torch.Tensor:
    """``observation`` of every transition as ``MinariExperienceReplay`` reads the local
    dataset (its memmap copy under ``tmp / name``)."""
    rb = MinariExperienceReplay(
        DATASET_ID, batch_size=4, root=tmp / name, download=False, load_from_local_minari=True
    )
    return rb[:]["observation"]


def main() -> int:
    logging.getLogger("torchrl").setLevel(logging.WARNING)  # its progress lines
    print(f"torchrl {torchrl.__version__}, minari {minari.__version__}")
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        os.environ["MINARI_DATASETS_PATH"] = str(tmp / "minari")  # read by both libraries
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # code_permalink / author: not given
            env = gym.make("Pendulum-v1")
            dataset = minari.create_dataset_from_buffers(DATASET_ID, episodes(), env=env)
        truth = torch.as_tensor(
            np.concatenate([e.observations[:-1] for e in dataset.iterate_episodes()])
        )
        theirs = torchrl_observations(tmp, "torchrl")
        print("minari.load_dataset, first observations:\n", truth[:3])
        print("MinariExperienceReplay, first observations:\n", theirs[:3])
        if torch.equal(theirs, truth):
            print("TorchRL returns the true values: fixed")
            return 0
        print(f"all zeros: {bool((theirs == 0).all())}")

        real = TensorDict.memmap_like
        TensorDict.memmap_like = lambda self, prefix=None, *args, **kwargs: self.memmap(prefix)
        try:  # line 470 with memmap (copies the contents) instead of memmap_like
            patched = torchrl_observations(tmp, "torchrl-patched")
        finally:
            TensorDict.memmap_like = real
        print(f"with memmap in place of memmap_like: true values {torch.equal(patched, truth)}")
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
