"""Hydra entry point of the studies (config ``conf/reproduce.yaml``, groups ``profile`` and
``study``): ``python -m disa_iql.reproduce [profile=default|smoke|paper] [study=<name>]``
(``what=<name>``: the same). Every study is a spec of :mod:`disa_iql.study`."""

from __future__ import annotations

import shlex
import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

# first: it imports the plugins, and a plugin's study imports disa_iql.study, which must not
# be half-imported then
import disa_iql.train.config  # noqa: F401
from disa_iql.errors import reported_errors
from disa_iql.reproduce.config import ReproduceConfig  # noqa: F401 (registers the schemas)
from disa_iql.study.engine import run_study
from disa_iql.study.registry import load_builtin
from disa_iql.train.runkey import REPO_ROOT

load_builtin()  # the built-in studies' schemas, before composition (plugins' are imported)


@hydra.main(version_base="1.3", config_path=str(REPO_ROOT / "conf"), config_name="reproduce")
def main(cfg: DictConfig) -> None:
    """``python -m disa_iql.reproduce`` / ``disa-reproduce``."""
    overrides = list(HydraConfig.get().overrides.task)
    command = shlex.join(["python", "-m", "disa_iql.reproduce", *overrides])
    try:
        with reported_errors():  # StudyError, ConfigError, ...: one line
            run_study(cfg, command, overrides)
    except KeyboardInterrupt:
        raise SystemExit(
            "reproduce: interrupted; finished runs are kept, rerun the same command to resume"
        ) from None


def cli() -> None:
    """:func:`main` with ``what=<name>`` read as ``study=<name>`` (the earlier option)."""
    sys.argv = [f"study={a[5:]}" if a.startswith("what=") else a for a in sys.argv]
    main()
