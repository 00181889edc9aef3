"""Penalty calibration: each penalty kind's batch-mean penalty at the start of training.

    python -m disa_iql.train.calibrate --kinds count,tv,kl --out calibration.json -- \
        task=ood data_dir=data/default experiment=laptop

For every kind of :data:`SCALE_KINDS` named, the DiSA-IQL algorithm of the training config
(``algo=disa_iql`` plus the overrides after ``--``) is built exactly as the training app
builds it at step 0 (same seed, dataset, preprocessing and visit counts) with that penalty at
``alpha_0 = 1``, and the mean of ``P`` over ``--batches`` batches is recorded: the penalty's
scale in the units of the run (reward units for ``count``, value units for the divergence
kinds, whose ``V(s')`` is that of the freshly initialised value network). The penalty-scale
study (:mod:`disa_iql.study.specs.ablation`) divides by these to put every kind on the
count penalty's nominal scale.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from disa_iql.data import open_dataset
from disa_iql.errors import reported_errors
from disa_iql.penalties import PENALTY_REGISTRY
from disa_iql.runinfo import code_version, machine, write_json
from disa_iql.train.app import CONFIG_DIR
from disa_iql.train.checkpoint import RunMeta, build_algorithm
from disa_iql.train.config import apply_experiment_learning_rate, validate
from disa_iql.train.seed_run import make_buffer

#: label -> (registered penalty, config fields set besides ``alpha_0``)
SCALE_KINDS: dict[str, tuple[str, dict[str, Any]]] = {
    "count": ("count", {}),
    "count_log1p": ("count", {"log1p": True}),
    "tv": ("tv", {}),
    "kl": ("kl", {}),
    "chi2": ("chi2", {}),
    "wasserstein": ("wasserstein", {}),
}


def penalty_config(kind: str, alpha_0: float) -> dict[str, Any]:
    """The ``algo.penalty`` node of ``kind`` (a :data:`SCALE_KINDS` label) at ``alpha_0``."""
    name, fields = SCALE_KINDS[kind]
    config = PENALTY_REGISTRY[name].Config(**fields, alpha_0=alpha_0)
    return dataclasses.asdict(config)


def mean_penalties(overrides: list[str], kinds: list[str], batches: int) -> dict[str, float]:
    """``kind -> mean P / alpha_0`` at step 0 of the DiSA-IQL run of ``overrides`` (CPU)."""
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["algo=disa_iql", *overrides])
    root = Path(cfg.task.dataset).resolve()
    validate(cfg, root)
    apply_experiment_learning_rate(cfg)
    torch.set_num_threads(cfg.threads)
    ds = open_dataset(root)
    device = torch.device("cpu")
    out = {}
    for kind in kinds:
        config = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        config["algo"]["penalty"] = penalty_config(kind, 1.0)
        torch.manual_seed(cfg.seed)  # the training app's initialisation of this seed
        algo = build_algorithm(RunMeta.from_dataset(config, ds), device)
        kind_cfg = OmegaConf.create({**OmegaConf.to_container(cfg), "algo": config["algo"]})
        sampler = torch.Generator().manual_seed(cfg.seed)
        buffer, _ = make_buffer(ds, algo, kind_cfg, device, sampler)
        with torch.no_grad():
            values = [float(algo.loss(buffer.sample())["penalty"]) for _ in range(batches)]
        out[kind] = sum(values) / len(values)
    return out


def main(argv: list[str] | None = None) -> None:
    """``python -m disa_iql.train.calibrate``: writes ``--out`` (JSON) and prints the means."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--kinds",
        default=",".join(SCALE_KINDS),
        help=f"comma-separated, of {', '.join(SCALE_KINDS)}",
    )
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("overrides", nargs="*", help="training overrides (after --)")
    args = parser.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    with reported_errors():
        unknown = sorted(set(kinds) - set(SCALE_KINDS))
        if unknown or args.batches < 1:
            raise SystemExit(
                f"calibrate: unknown kinds {unknown} (valid: "
                f"{', '.join(SCALE_KINDS)}) or --batches < 1"
            )
        t0 = time.perf_counter()
        means = mean_penalties(list(args.overrides), kinds, args.batches)
        record = {
            "mean_penalty_at_alpha_1": means,
            "batches": args.batches,
            "overrides": list(args.overrides),
            "machine": machine(),
            "code_version": code_version(),
            "wall_s": time.perf_counter() - t0,
        }
        write_json(args.out, record)
    for kind, value in means.items():
        print(f"{kind:12s} mean P at alpha_0 = 1: {value:.4g}")
    print(f"written to {args.out}")


if __name__ == "__main__":
    main()
