"""``python -m disa_iql.behavior``: train the behaviour policy (conf/train_behavior.yaml).

Examples::

    python -m disa_iql.behavior                       # SAC + BER, seed 0
    python -m disa_iql.behavior behavior=sac          # plain SAC baseline, same budget
    python -m disa_iql.behavior behavior.total_env_steps=20000 behavior.eval_goals=50

Rerunning a stopped or killed run's command continues it from its last evaluation
(``<run dir>/state/``; a larger ``behavior.total_env_steps`` extends a finished run);
``resume=false`` starts it over.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers.wandb import WandbLogger

from disa_iql.behavior.config import BehaviorConfig, register_behavior_configs
from disa_iql.behavior.sac import train_behavior
from disa_iql.behavior.state import check_run_dir, run_config
from disa_iql.errors import reported_errors
from disa_iql.runinfo import code_version, write_json

register_behavior_configs()


def _logger(cfg: DictConfig, run_dir: Path) -> WandbLogger | None:
    if cfg.logger.wandb == "disabled":
        return None
    return WandbLogger(
        exp_name=f"{cfg.behavior.name}_seed{cfg.seed}",
        offline=cfg.logger.wandb == "offline",
        save_dir=str(run_dir),
        project=cfg.logger.project,
        config=OmegaConf.to_container(cfg, resolve=True),
    )


@hydra.main(version_base="1.3", config_path="../../conf", config_name="train_behavior")
def main(cfg: DictConfig) -> None:
    """``python -m disa_iql.behavior``; expected errors print one line."""
    with reported_errors():
        _train(cfg)


def _train(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.set_num_threads(cfg.threads)
    behavior: BehaviorConfig = OmegaConf.to_object(cfg.behavior)
    if cfg.resume:  # refuse a state of another config before config.json is replaced
        check_run_dir(run_dir, run_config(behavior, cfg.seed))
    write_json(run_dir / "config.json", OmegaConf.to_container(cfg, resolve=True))
    write_json(run_dir / "code_version.json", {"code_version": code_version()})
    logger = _logger(cfg, run_dir)
    summary = train_behavior(behavior, run_dir, cfg.seed, logger, resume=cfg.resume)
    write_json(run_dir / "summary.json", {k: v for k, v in summary.items() if k != "evaluations"})
    source = run_dir / ("medium" if behavior.medium_band else "best")
    if cfg.export_dir and source.exists():
        export = Path(cfg.export_dir)
        export.mkdir(parents=True, exist_ok=True)
        for name in ("policy.pt", "policy.json", "replay.json"):
            if (source / name).exists():
                shutil.copy2(source / name, export / name)
        if (source / "replay").exists():
            shutil.rmtree(export / "replay", ignore_errors=True)
            shutil.copytree(source / "replay", export / "replay")
    print(f"\nbehaviour policy {behavior.name} (seed {cfg.seed}) in {run_dir}")
    best = summary["best_success_rate"]
    print(f"  best success rate   {best:.3f} on {behavior.eval_goals} goals")
    resumed = summary["resumed_from_env_steps"]
    resumed = "no" if resumed is None else f"from env step {resumed:,}"
    print(f"  resumed             {resumed}")
    print(f"  env steps           {summary['env_steps']:,}")
    print(f"  gradient steps      {summary['grad_steps']:,}")
    print(f"  wall time           {summary['wall_min']:.1f} min")
    if behavior.medium_band:
        step = summary["medium_env_steps"]
        found = f"at {step:,} env steps" if step else "not reached: no evaluation in the band"
        print(f"  medium snapshot     {found} (band {behavior.medium_band})")
    if summary["interrupted"]:
        print(
            "  interrupted         yes (Ctrl-C): checkpoints and training state up to the last "
            "evaluation kept; rerun the command to resume"
        )
    if cfg.export_dir:
        print(f"  exported {source.name:<10} {cfg.export_dir}")


if __name__ == "__main__":
    main()
