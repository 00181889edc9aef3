"""Minari export / import of offline datasets (``pip install -e ".[minari]"``).

``python -m disa_iql.data export-minari DATASET --id soft-snake/ood-v0 [--root DIR]
[--overwrite]`` and ``python -m disa_iql.data import-minari ID --out DIR [--root DIR]
[--overwrite] [--env-id ID]``. ``--root`` is a Minari datasets root (default
``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``).

Our rows are transitions (``observation``, ``action``, ``next/...``), episodes contiguous and
delimited by ``next/done``; a Minari episode of T steps holds ``observations`` [T + 1, obs],
``actions`` [T, act], ``rewards`` / ``terminations`` / ``truncations`` [T] and ``infos``
[T + 1] (entry t describes ``observations[t]``, entry 0 is the reset's). The export keeps
``goal`` (m) and ``success`` in ``infos`` and our metadata (normalisation statistics, the
behaviour checkpoint's SHA-256, ...) under the Minari metadata key ``disa_iql``, so importing
an export gives back the same arrays bit for bit. A dataset of SoftSnake-v0 made elsewhere
may lack those infos: goals then come from the first observation (dx, dy = goal - COM, the COM
starts at the origin), success from ``terminations``, and an episode that ends with neither
flag counts as truncated.

An import converts SoftSnake-v0 data only: the env spec must name ``SoftSnake-v0`` (``--env-id
ID`` accepts a dataset recorded under ``ID``, ``none`` one without env spec), the actions lie
within the env's bounds and the goals (infos, else first observations) in its goal annulus,
agreeing with the first observations. An export is written aside, in a hidden
``.<name>.partial-*`` directory next to its place that Minari does not list, and renamed into
place once complete, as ``DatasetWriter`` publishes ours; a killed export leaves only that
directory, which the next export deletes. An export that another tool or an older version
left unfinished is reported as broken (import and export), and ``--overwrite`` replaces it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import re
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from disa_iql.data.info import episode_summary
from disa_iql.data.layout import FIELDS, FLOAT_DTYPE, DatasetExistsError, key_name
from disa_iql.data.normalize import NormStats
from disa_iql.data.storage import OfflineDataset, open_dataset
from disa_iql.data.validate import actions_outside, check_contents, check_normalization
from disa_iql.data.writer import DatasetWriter, recover
from disa_iql.errors import (
    DISK_ERRNOS,
    ConfigError,
    DatasetError,
    OutputError,
    UserError,
    reported_errors,
)
from disa_iql.runinfo import code_version
from disa_iql.signals import GracefulStop
from envs.factory import ENV_SETTINGS, action_bounds
from envs.goals import in_goal_region
from envs.gym_wrapper import GYM_ID, SoftSnakeGymEnv
from envs.soft_snake import ACTION_DIMS, OBS_DIMS

#: Minari metadata entry holding our ``metadata.json`` (less the per-file array records)
METADATA_KEY = "disa_iql"
#: SoftSnakeEnv's defaults, for datasets whose env spec does not set them
ENV_DEFAULTS: dict[str, Any] = {"goal_region": "full", "radius_range": [0.3, 0.8], "max_steps": 150}
INSTALL = 'pip install -e ".[minari]"'
#: the message of a conversion stopped by a signal (Ctrl-C, SIGTERM) before it finished
STOPPED = "conversion stopped, its partial write deleted"
#: ``env_id`` (``--env-id``) of a Minari dataset that records no env spec
NO_ENV = "none"
#: slack of the goal / first observation agreement, m (both are float32 of the same goal)
GOAL_SLACK = 1e-6


def _minari() -> Any:
    """The ``minari`` module, or a ``UserError`` saying how to install it."""
    try:
        import minari
    except ImportError as err:
        raise UserError(f"Minari is not installed ({err}); {INSTALL}") from None
    return minari


@contextlib.contextmanager
def minari_root(root: str | Path | None) -> Iterator[Path]:
    """Point Minari at the datasets root ``root`` inside the block (``None``: its default);
    yields the root in use."""
    from minari.storage import get_dataset_path

    previous = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).absolute())
    try:
        yield get_dataset_path()
    finally:
        if previous is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous


def _check_id(dataset_id: str) -> None:
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except (ValueError, TypeError):  # TypeError: no version (minari 0.5 parses None as int)
        raise ConfigError(
            f"Minari dataset id {dataset_id!r} is malformed: use (namespace/)name-v<version>, "
            "e.g. soft-snake/ood-v0"
        ) from None


def gym_env(env: dict) -> SoftSnakeGymEnv:
    """SoftSnake-v0 made from ``metadata.json["env"]``, with its ``EnvSpec`` (kwargs) set."""
    kwargs = {k: env[k] for k in ENV_SETTINGS if k in env}
    kwargs["radius_range"] = list(kwargs.get("radius_range", ENV_DEFAULTS["radius_range"]))
    made = SoftSnakeGymEnv(**{**kwargs, "radius_range": tuple(kwargs["radius_range"])})
    made.spec = dataclasses.replace(gym.spec(GYM_ID), kwargs=kwargs)
    return made


def _episode_buffers(data: TensorDict, stop: GracefulStop) -> Iterator[Any]:
    """One Minari ``EpisodeBuffer`` per episode of ``data`` [N] (rows of whole episodes);
    a signal caught by ``stop`` ends the export before the next episode."""
    from minari.data_collector import EpisodeBuffer

    a = {key_name(f.key): data.get(f.key).numpy() for f in FIELDS}
    ends = (np.flatnonzero(a["next/done"][:, 0]) + 1).tolist()
    for index, (start, end) in enumerate(zip([0, *ends[:-1]], ends, strict=True)):
        stop.exit_if_requested(STOPPED)
        rows = {name: array[start:end] for name, array in a.items()}
        goal, success = rows["goal"], rows["next/success"][:, 0]
        yield EpisodeBuffer(
            id=index,
            options={"goal": goal[0].tolist()},
            observations=np.concatenate([rows["observation"], rows["next/observation"][-1:]]),
            actions=rows["action"],
            rewards=rows["next/reward"][:, 0],
            terminations=rows["next/terminated"][:, 0],
            truncations=rows["next/truncated"][:, 0],
            infos={
                "goal": np.concatenate([goal, goal[-1:]]),
                "success": np.concatenate([[False], success]),
            },
        )


def export_problem(path: Path) -> str | None:
    """Why the Minari dataset directory ``path`` is not a finished dataset (an interrupted
    write, or damage since), or ``None``: its metadata records the end of the write
    (``dataset_size``, which Minari writes last) and in HDF5 the file opens and holds every
    episode the metadata counts."""
    data = path / "data"
    try:
        meta = json.loads((data / "metadata.json").read_text())
    except (OSError, ValueError) as err:
        return f"no readable data/metadata.json ({err})"
    if not isinstance(meta, dict) or "dataset_size" not in meta:
        return "its data/metadata.json records no finished write"
    if meta.get("data_format") != "hdf5":
        return None
    import h5py

    try:
        with h5py.File(data / "main_data.hdf5", "r") as file:
            n_episodes = len(file)
    except OSError as err:
        return f"data/main_data.hdf5 is unreadable ({err})"
    if n_episodes != meta.get("total_episodes"):
        return (
            f"data/main_data.hdf5 holds {n_episodes} episodes, data/metadata.json counts "
            f"{meta.get('total_episodes')}"
        )
    return None


def _not_a_minari_dataset(path: Path) -> str | None:
    """Why ``path`` is not a Minari dataset directory (a directory holding ``data/`` only),
    or ``None``: what ``--overwrite`` may replace (a broken one included)."""
    if path.is_symlink() or not path.is_dir():
        return "a symbolic link" if path.is_symlink() else "not a directory"
    entries = sorted(p.name for p in path.iterdir())
    data = path / "data"
    if entries != ["data"] or data.is_symlink() or not data.is_dir():
        return f"it holds {entries}, not a data/ directory alone"
    return None


class _ExportWriter(DatasetWriter):
    """Stages the Minari dataset ``dataset_id`` aside and renames it into place, with
    ``DatasetWriter``'s staging: its locked ``.<name>.partial-*`` directory next to ``path``
    (Minari lists no hidden directory), deleted on an exception or a signal, and by the next
    export once a killed one left it; its renames (``overwrite``: the old dataset aside first,
    restored if the process dies in between). Minari writes under ``root``, a private datasets
    root in that directory; ``publish_export`` moves the dataset to ``path``. Only the staging
    is used, not ``write`` / ``publish`` (our format)."""

    ELSEWHERE_HINT = "export under another root (--root DIR)"

    def __init__(self, path: Path, dataset_id: str, overwrite: bool) -> None:
        self.dataset_id = dataset_id
        super().__init__(path, overwrite=overwrite)
        self.root = self._tmp / "root"

    def _check_target(self) -> None:
        """``DatasetExistsError`` unless ``path`` is free, or ``overwrite`` and it holds a
        Minari dataset; a broken one is named as such."""
        if not (self.path.exists() or self.path.is_symlink()):
            return
        if self.overwrite:
            problem = _not_a_minari_dataset(self.path)
            if problem:
                raise DatasetExistsError(
                    f"{self.path}: refusing to overwrite it, it is not a Minari dataset "
                    f"({problem}); move or delete it yourself, or export under another id"
                )
            return
        delete = f"delete it (minari delete {self.dataset_id})"
        broken = export_problem(self.path)
        if broken:
            raise DatasetExistsError(
                f"{self.path}: the Minari dataset {self.dataset_id!r} there is broken ({broken}; "
                f"an interrupted export?); re-export with --overwrite (overwrite=True) to "
                f"replace it, or {delete}"
            )
        raise DatasetExistsError(
            f"{self.path}: a Minari dataset {self.dataset_id!r} already exists; pass --overwrite "
            f"(overwrite=True) to replace it, {delete} or export under another version (e.g. -v1)"
        )

    def publish_export(self) -> Path:
        """Move the dataset Minari wrote under ``root`` to ``path``."""
        self._publish(self.root / self.dataset_id)
        return self.path


def _disk_errno(err: OSError | RuntimeError) -> int | None:
    """The error number of ``DISK_ERRNOS`` (full disk, quota, read-only, forbidden) that
    ``err`` reports, or ``None``: an ``OSError``'s, or the one h5py names in its message
    (``errno = 28, ...``; a failed flush is a ``RuntimeError``)."""
    code = getattr(err, "errno", None)
    if code is None and (match := re.search(r"errno = (\d+),", str(err))):
        code = int(match.group(1))
    return code if code in DISK_ERRNOS else None


def _create_arguments(ds: OfflineDataset) -> dict[str, Any]:
    """``minari.create_dataset_from_buffers``' keyword arguments for ``ds`` but the buffers."""
    meta = ds.metadata
    env = gym_env(meta["env"])
    behavior = meta.get("behavior") or {}
    description = (
        f"DiSA-IQL zoo dataset {meta.get('name')!r}: {meta['n_episodes']} episodes, "
        f"{meta['n_transitions']} steps of {GYM_ID} {env.spec.kwargs}; behaviour policy "
        f"{behavior.get('kind')} (checkpoint sha256 {behavior.get('sha256')})"
    )
    return {
        "env": env,
        "eval_env": dataclasses.replace(
            env.spec, kwargs={**env.spec.kwargs, "goal_region": "full"}
        ),
        "algorithm_name": f"behaviour policy: {behavior.get('kind')}",
        "author": "disa-iql-zoo",
        "description": description,
        "data_format": "hdf5",
    }


def _write_export(minari: Any, ds: OfflineDataset, dataset_id: str) -> None:
    """Write ``ds`` as the Minari dataset ``dataset_id`` under the current Minari root, our
    metadata under ``METADATA_KEY``; a signal stops it between episodes (``SystemExit``)."""
    ours = {k: v for k, v in ds.metadata.items() if k not in ("arrays", "complete")}
    ours["exported"] = {"from": str(ds.path), "code_version": code_version()}
    with GracefulStop() as stop, warnings.catch_warnings():  # no author_email to give
        warnings.filterwarnings("ignore", category=UserWarning, module="minari")
        created = minari.create_dataset_from_buffers(
            dataset_id, _episode_buffers(ds.data, stop), **_create_arguments(ds)
        )
        stop.exit_if_requested(STOPPED)  # a signal while minari wrote the files
    created.storage.update_metadata({METADATA_KEY: ours})


def _ensure_namespace(dataset_id: str) -> None:
    """Create the namespace of ``dataset_id`` under the current Minari root if it is missing."""
    from minari.dataset.minari_dataset import parse_dataset_id
    from minari.namespace import create_namespace, list_local_namespaces

    namespace = parse_dataset_id(dataset_id)[0]
    if namespace is not None and namespace not in list_local_namespaces():
        create_namespace(namespace)


def export_minari(
    dataset: str | Path | OfflineDataset,
    dataset_id: str,
    root: str | Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Write ``dataset`` (a path or an open dataset) as the Minari dataset ``dataset_id`` under
    the Minari root ``root``; returns its directory. Written aside and renamed into place:
    nothing appears there unless the export completes. ``DatasetExistsError`` if the id is
    taken (``overwrite``: replace the Minari dataset there); ``OutputError`` on a full disk."""
    minari = _minari()
    _check_id(dataset_id)
    ds = dataset if isinstance(dataset, OfflineDataset) else open_dataset(dataset)
    with minari_root(root) as base:
        from minari.storage import get_dataset_path

        path = get_dataset_path(dataset_id)
        _ensure_namespace(dataset_id)
        with _ExportWriter(path, dataset_id, overwrite) as writer:
            try:
                with minari_root(writer.root):
                    _write_export(minari, ds, dataset_id)
                writer.publish_export()
            except (OSError, RuntimeError) as err:
                code = _disk_errno(err)
                if code is None:
                    raise
                raise OutputError(
                    f"cannot write the Minari dataset {dataset_id!r} under {base}: "
                    f"{os.strerror(code)}; nothing was published: free space or fix the "
                    f"permissions there, or {_ExportWriter.ELSEWHERE_HINT} (--debug: the "
                    "writer's error)"
                ) from err
    return path


def _load(dataset_id: str) -> Any:
    """``minari.load_dataset(dataset_id)`` from the current root, or a ``DatasetError`` if it
    is missing or broken (an interrupted write of another tool or an older export)."""
    minari = _minari()
    from minari.storage import get_dataset_path

    _check_id(dataset_id)
    path = get_dataset_path(dataset_id)
    if not path.exists():
        recover(path)  # an export killed while it replaced the dataset: the old one back
    if not (path / "data").exists():
        raise DatasetError(
            f"no Minari dataset {dataset_id!r} under {get_dataset_path()} (pass --root DIR or "
            "set MINARI_DATASETS_PATH; `minari list local` lists what is there)"
        )
    broken = export_problem(path)
    if broken:
        raise DatasetError(
            f"{path}: the Minari dataset {dataset_id!r} is broken ({broken}; an interrupted "
            f"export?); re-export it (export-minari DATASET --id {dataset_id} --overwrite) or "
            f"delete it (minari delete {dataset_id})"
        )
    return minari.load_dataset(dataset_id)


def _check_env_id(dataset_id: str, mds: Any, env_id: str) -> str:
    """The env id that ``mds``'s env spec records (``NO_ENV`` if none); ``DatasetError``
    unless it is ``env_id`` (SoftSnake-v0's, or the one the caller accepts in its place)."""
    recorded = NO_ENV if mds.env_spec is None else mds.env_spec.id
    if recorded != env_id:
        found = "records no env spec" if recorded == NO_ENV else f"was recorded on {recorded!r}"
        raise DatasetError(
            f"Minari dataset {dataset_id!r} {found}, not {env_id!r}: only {GYM_ID} data converts; "
            f"if it is {GYM_ID} data, pass --env-id {recorded} (env_id={recorded!r})"
        )
    return recorded


def _action_mode(dataset_id: str, mds: Any, ours: dict | None) -> str:
    """The action mode recorded in ``ours`` or the env spec, else the one of the action size."""
    spec_kwargs = mds.env_spec.kwargs if mds.env_spec is not None else {}
    mode = (ours or {}).get("env", {}).get("action_mode") or spec_kwargs.get("action_mode")
    if mode is not None:
        if mode not in ACTION_DIMS:
            raise DatasetError(f"Minari dataset {dataset_id!r}: unknown action_mode {mode!r}")
        return mode
    shape = getattr(mds.action_space, "shape", None)
    for name, dim in ACTION_DIMS.items():
        if shape == (dim,):
            return name
    options = ", ".join(f"({d},) for action_mode {m!r}" for m, d in ACTION_DIMS.items())
    raise DatasetError(
        f"Minari dataset {dataset_id!r}: action space has shape {shape}, expected {options}"
    )


def check_spaces(dataset_id: str, observation_space: Any, action_space: Any, mode: str) -> None:
    """Both spaces are float Boxes of SoftSnake-v0's shapes for ``mode``, else ``DatasetError``
    naming the expected and found shapes."""
    expected = {"observation": (OBS_DIMS[mode],), "action": (ACTION_DIMS[mode],)}
    found = {"observation": observation_space, "action": action_space}
    for name, space in found.items():
        if not isinstance(space, gym.spaces.Box) or space.shape != expected[name]:
            what = f"shape {space.shape}" if isinstance(space, gym.spaces.Box) else f"{space}"
            raise DatasetError(
                f"Minari dataset {dataset_id!r}: {name} space has {what}, expected a Box of shape "
                f"{expected[name]} ({GYM_ID}, action_mode {mode!r})"
            )


def _check_episode(
    where: str, act: np.ndarray, obs: np.ndarray, goal: np.ndarray, from_infos: bool, env: dict
) -> None:
    """The actions [T, act] lie within ``env``'s bounds and the goal (rows [n, 2]) in its goal
    region; a goal from infos holds still and agrees with the first observation (dx, dy =
    goal - COM, the COM starts at the origin); else ``DatasetError``."""
    mode = env["action_mode"]
    problem = actions_outside(torch.as_tensor(act), *action_bounds(mode))
    if problem:
        raise DatasetError(
            f"{where}: {problem}, {GYM_ID}'s for action_mode {mode!r} (not {GYM_ID} data?)"
        )
    first = obs[0, :2]
    if from_infos and bool((goal != goal[0]).any()):
        raise DatasetError(f"{where}: infos/goal changes within the episode (one goal each)")
    if from_infos and float(np.abs(first - goal[0]).max()) > GOAL_SLACK:
        raise DatasetError(
            f"{where}: infos/goal {goal[0].tolist()} m differs from the first observation's "
            f"(dx, dy) {first.tolist()} m; in {GYM_ID} data they agree (the COM starts at the "
            "origin)"
        )
    region, radii = env["goal_region"], tuple(env["radius_range"])
    if not bool(in_goal_region(torch.as_tensor(goal[0]), region, radii)):
        source = "infos/goal" if from_infos else "the goal (first observation's dx, dy)"
        raise DatasetError(
            f"{where}: {source} {goal[0].tolist()} m lies outside {GYM_ID}'s goal region "
            f"{region!r} of radius_range {list(radii)} m (not {GYM_ID} data?)"
        )


def _episode_rows(dataset_id: str, episode: Any, index: int, env: dict) -> TensorDict:
    """Our rows (layout keys) of one Minari ``EpisodeData`` of the env ``env`` (our
    ``metadata.json["env"]``), checked by ``_check_episode``; TensorDict [T]."""
    mode = env["action_mode"]
    t = len(episode.rewards)
    where = f"Minari dataset {dataset_id!r}, episode {episode.id}"
    if t == 0:
        raise DatasetError(f"{where}: has no step")
    infos = episode.infos or {}
    obs = np.asarray(episode.observations)
    arrays = {
        "observations": (obs, (t + 1, OBS_DIMS[mode])),
        "actions": (np.asarray(episode.actions), (t, ACTION_DIMS[mode])),
        "rewards": (np.asarray(episode.rewards), (t,)),
        "terminations": (np.asarray(episode.terminations, dtype=bool), (t,)),
        "truncations": (np.asarray(episode.truncations, dtype=bool).copy(), (t,)),
        "infos/goal": (np.asarray(infos.get("goal", np.zeros((t + 1, 2)))), (t + 1, 2)),
        "infos/success": (np.asarray(infos.get("success", np.zeros(t + 1)), bool), (t + 1,)),
    }
    for name, (array, shape) in arrays.items():
        if array.shape != shape:
            raise DatasetError(f"{where}: {name} of shape {array.shape}, expected {shape}")
    act, terminated, truncated = (arrays[k][0] for k in ("actions", "terminations", "truncations"))
    early = np.flatnonzero((terminated | truncated)[:-1])
    if len(early):
        raise DatasetError(f"{where}: ends at step {early[0]} before its last step {t - 1}")
    truncated[-1] |= ~terminated[-1]  # an episode cut short without a flag: a time limit
    goal = arrays["infos/goal"][0] if "goal" in infos else np.repeat(obs[:1, :2], t, 0)
    _check_episode(where, act, obs, goal, "goal" in infos, env)
    goal = goal[:t]
    success = arrays["infos/success"][0][1:] if "success" in infos else terminated

    def column(x: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x)).to(dtype).reshape(t, -1)

    flag = torch.bool
    return TensorDict(
        {
            "observation": column(obs[:-1], FLOAT_DTYPE),
            "action": column(act, FLOAT_DTYPE),
            "goal": column(goal, FLOAT_DTYPE),
            "episode": torch.full((t,), index, dtype=torch.int64),
            "step": torch.arange(t, dtype=torch.int64),
            "next": {
                "observation": column(obs[1:], FLOAT_DTYPE),
                "reward": column(episode.rewards, FLOAT_DTYPE),
                "done": column(terminated | truncated, flag),
                "terminated": column(terminated, flag),
                "truncated": column(truncated, flag),
                "success": column(success, flag),
            },
        },
        batch_size=[t],
    )


def _import_metadata(dataset_id: str, mds: Any, ours: dict | None, mode: str, env_id: str) -> dict:
    """``metadata.json`` entries of an import (before statistics): ours if the export kept
    them, else built from the Minari metadata and env spec (of the env id ``env_id``)."""
    imported = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    source = {"dataset_id": dataset_id, "env_id": env_id, "imported": imported}
    if ours is not None:
        drop = ("format", "format_version", "n_transitions", "arrays", "complete", "exported")
        return {**{k: v for k, v in ours.items() if k not in drop}, "minari": source}
    spec = mds.env_spec
    kwargs = spec.kwargs if spec is not None else {}
    env = {
        **ENV_DEFAULTS,
        **{k: kwargs[k] for k in ENV_SETTINGS if k in kwargs},
        "action_mode": mode,
    }
    if "max_steps" not in kwargs and spec is not None and spec.max_episode_steps:
        env["max_steps"] = spec.max_episode_steps
    env["radius_range"] = list(env["radius_range"])
    meta = mds.storage.metadata
    return {
        "created": source["imported"],
        "code_version": code_version(),
        "env": env,
        "behavior": {
            "kind": "minari",
            "algorithm_name": meta.get("algorithm_name"),
            "path": None,
            "sha256": None,
        },
        "noise": {"std": None, "epsilon": None},
        "seed": None,
        "minari": source,
    }


class _ImportWriter(DatasetWriter):
    """``DatasetWriter`` whose errors name import-minari's flags."""

    OVERWRITE_HINT = "pass --overwrite (overwrite=True)"
    ELSEWHERE_HINT = "import elsewhere (--out DIR)"


def import_minari(
    dataset_id: str,
    out: str | Path,
    root: str | Path | None = None,
    overwrite: bool = False,
    chunk_transitions: int = 1 << 18,
    env_id: str = GYM_ID,
) -> OfflineDataset:
    """Convert the Minari dataset ``dataset_id`` (under the root ``root``) into our format at
    ``out`` (written by ``DatasetWriter``, checked before it is published); returns it open.
    Its env spec must name ``env_id`` (default SoftSnake-v0; ``NO_ENV``: it has none) and its
    episodes pass ``_check_episode``; else ``DatasetError``."""
    _minari()
    with minari_root(root):
        mds = _load(dataset_id)
        recorded = _check_env_id(dataset_id, mds, env_id)
        ours = mds.storage.metadata.get(METADATA_KEY)
        mode = _action_mode(dataset_id, mds, ours)
        check_spaces(dataset_id, mds.observation_space, mds.action_space, mode)
        metadata = _import_metadata(dataset_id, mds, ours, mode, recorded)
        with _ImportWriter(out, overwrite=overwrite) as writer:
            rows: list[TensorDict] = []
            n_episodes = 0
            # Ctrl-C / SIGTERM stop the reading between episodes; leaving the writer deletes
            # the write (consolidating and publishing stay outside: a Ctrl-C there aborts)
            with GracefulStop() as stop:
                for n_episodes, episode in enumerate(mds.iterate_episodes(), start=1):
                    stop.exit_if_requested(STOPPED)
                    rows.append(_episode_rows(dataset_id, episode, n_episodes - 1, metadata["env"]))
                    if sum(len(r) for r in rows) >= chunk_transitions:
                        writer.write(torch.cat(rows))
                        rows = []
                if rows:
                    writer.write(torch.cat(rows))
                stop.exit_if_requested(STOPPED)
            if n_episodes == 0:
                raise DatasetError(f"Minari dataset {dataset_id!r} holds no episode")
            data = writer.consolidate()
            if ours is None:
                stats = NormStats.compute(
                    data.get("observation"), data.get(("next", "reward")), *action_bounds(mode)
                )
                metadata["normalization"] = stats.to_dict()
            metadata |= {
                "name": writer.path.name,
                "n_episodes": n_episodes,
                "obs_dim": OBS_DIMS[mode],
                "act_dim": ACTION_DIMS[mode],
                "summary": episode_summary(data),
            }
            _check_before_publish(dataset_id, writer.path, data, metadata)
            del data
            writer.publish(metadata)
    return open_dataset(out)


def _check_before_publish(dataset_id: str, path: Path, data: TensorDict, metadata: dict) -> None:
    """The checks ``open_dataset`` runs on the contents, so a bad import is never published."""
    arrays = {key_name(f.key): {"file": f"{key_name(f.key)}.memmap"} for f in FIELDS}
    try:
        check_normalization(path / "metadata.json", {**metadata, "arrays": arrays})
        check_contents(path, data, {**metadata, "arrays": arrays})
    except DatasetError as err:
        raise DatasetError(
            f"Minari dataset {dataset_id!r} does not convert to a valid dataset: {err}"
        ) from None


def minari_summary(dataset_id: str, root: str | Path | None = None) -> dict:
    """Summary of the Minari dataset ``dataset_id`` as ``minari.load_dataset`` reads it back:
    episodes, steps, spaces, env spec, success rate (an episode ending ``terminated``), episode
    lengths, returns and our metadata entry's normalisation / behaviour hash if present."""
    with minari_root(root) as base:
        mds = _load(dataset_id)
        lengths, returns, success = [], [], []
        for episode in mds.iterate_episodes():
            lengths.append(len(episode.rewards))
            returns.append(float(np.sum(episode.rewards, dtype=np.float64)))
            success.append(bool(episode.terminations[-1]))
        ours = mds.storage.metadata.get(METADATA_KEY) or {}
        spec = mds.env_spec
        return {
            "dataset_id": dataset_id,
            "path": str(base / dataset_id),
            "total_episodes": mds.total_episodes,
            "total_steps": mds.total_steps,
            "observation_space": str(mds.observation_space),
            "action_space": str(mds.action_space),
            "env_spec": None if spec is None else f"{spec.id} {spec.kwargs}",
            "success_rate": float(np.mean(success)) if success else None,
            "mean_episode_length": float(np.mean(lengths)) if lengths else None,
            "max_episode_length": max(lengths, default=None),
            "return_mean": float(np.mean(returns)) if returns else None,
            "normalization": ours.get("normalization"),
            "behavior_sha256": (ours.get("behavior") or {}).get("sha256"),
        }


def format_minari_summary(s: dict) -> str:
    """Human-readable lines of ``minari_summary``."""
    lines = [
        f"Minari dataset {s['dataset_id']!r} at {s['path']} (read back by minari.load_dataset)",
        f"  env spec        {s['env_spec']}",
        f"  observations    {s['observation_space']}",
        f"  actions         {s['action_space']}",
        f"  episodes        {s['total_episodes']}",
        f"  steps           {s['total_steps']}",
    ]
    if s["success_rate"] is not None:
        lines += [
            f"  success rate    {s['success_rate']:.3f}",
            f"  episode length  mean {s['mean_episode_length']:.1f}, max {s['max_episode_length']}",
            f"  return          mean {s['return_mean']:.2f}",
        ]
    norm = s["normalization"]
    if norm is not None:
        lines.append(
            f"  normalisation   reward [{norm['reward_min']:.3f}, {norm['reward_max']:.3f}], "
            f"obs mean/std of {len(norm['obs_mean'])} dims (Minari metadata {METADATA_KEY!r})"
        )
    lines.append(f"  behaviour hash  {s['behavior_sha256']}")
    return "\n".join(lines)


def main(command: str, argv: list[str]) -> None:
    """``export-minari DATASET --id ID [--root DIR] [--overwrite]`` or ``import-minari ID --out
    DIR [--root DIR] [--overwrite] [--env-id ID]``; an expected error prints ``error: ...`` and
    exits with status 2."""
    prog = f"python -m disa_iql.data {command}"
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    root_help = "Minari datasets root (default: $MINARI_DATASETS_PATH or ~/.minari/datasets)"
    if command == "export-minari":
        parser.add_argument("dataset", type=Path, help="our dataset directory (e.g. data/ood)")
        parser.add_argument("--id", required=True, help="Minari id, e.g. soft-snake/ood-v0")
        parser.add_argument(
            "--overwrite", action="store_true", help="replace the Minari dataset of that id"
        )
    else:
        parser.add_argument("id", help="Minari dataset id, e.g. soft-snake/ood-v0")
        parser.add_argument("--out", type=Path, required=True, help="our dataset directory")
        parser.add_argument("--overwrite", action="store_true", help="replace our dataset there")
        parser.add_argument(
            "--env-id",
            default=GYM_ID,
            help=f"env id the dataset's env spec must record (default {GYM_ID}; another id: "
            f"{GYM_ID} data recorded under it; {NO_ENV!r}: a dataset without env spec)",
        )
    parser.add_argument("--root", type=Path, help=root_help)
    parser.add_argument("--debug", action="store_true", help="full tracebacks of errors")
    args = parser.parse_args(argv)
    with reported_errors(debug=args.debug):
        if command == "export-minari":
            path = export_minari(args.dataset, args.id, args.root, overwrite=args.overwrite)
            print(f"exported {args.dataset} -> {path}")
            print(format_minari_summary(minari_summary(args.id, args.root)))
        else:
            ds = import_minari(
                args.id, args.out, args.root, overwrite=args.overwrite, env_id=args.env_id
            )
            print(
                f"imported Minari dataset {args.id!r} -> {ds.path}: {ds.n_episodes} episodes, "
                f"{len(ds)} transitions (train on it: task.dataset={ds.path})"
            )
