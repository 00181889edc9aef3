"""The training loop shared by every algorithm: sample, update, log, evaluate, checkpoint."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Protocol

from tensordict import TensorDictBase
from tqdm import tqdm

from disa_iql.algorithms import Algorithm
from disa_iql.signals import GracefulStop

Row = dict[str, Any]


class SimulatedFailure(RuntimeError):
    """Raised by ``experiment.fail_at_step`` (tests of crash and resume)."""


def scalar_losses(out: TensorDictBase) -> Row:
    """The scalar entries of a loss output (``loss_*``, ``alpha``, ``penalty``...) as floats."""
    return {k: float(v) for k, v in out.items() if v.numel() == 1}


class RunHooks(Protocol):
    """What the loop calls on each run it trains (:class:`~disa_iql.train.seed_run.SeedRun`)."""

    def eval_metrics(self, n_goals: int) -> dict[str, float]:
        """The metrics of the run's current policy on ``n_goals`` goals."""

    def log(self, row: Row) -> None:
        """Receives ``{"step", losses..., "eval_<metric>"...}`` at every log or eval step."""

    def save(self, step: int) -> None:
        """Write a checkpoint after ``step``."""


def train_loop(
    algo: Algorithm,
    sample: Callable[[], TensorDictBase],
    experiment: Any,
    start_step: int,
    runs: Sequence[RunHooks],
) -> None:
    """Run gradient steps ``start_step + 1 .. experiment.steps`` of one run, or of several
    seeds stacked into one ``algo`` (a :class:`~disa_iql.algorithms.stacked.StackedAlgorithm`
    whose loss terms have a leading seed dim, one entry per run).

    Args:
        sample: the next batch (``[B]``, or ``[S, B]`` for S stacked runs).
        experiment: the ``experiment`` config (steps, intervals, goal counts).
        runs: each run's evaluation, log and checkpoint hooks: a row at every log or
            evaluation step; a checkpoint every ``checkpoint_interval``, at the last step,
            and when a stop signal arrived.
    """
    exp = experiment
    bar = tqdm(total=exp.steps, initial=start_step, disable=not exp.progress, desc=algo.name)
    with GracefulStop() as stop, bar:
        for step in range(start_step + 1, exp.steps + 1):
            out = algo.update(sample())
            per_run = out.unbind(0) if out.batch_dims else (out,)
            for run, run_out in zip(runs, per_run, strict=True):
                row: Row = {}
                if step % exp.log_interval == 0 or step == exp.steps:
                    row |= scalar_losses(run_out)
                if step % exp.eval_interval == 0:
                    metrics = run.eval_metrics(exp.eval_goals)
                    row |= {f"eval_{k}": v for k, v in metrics.items()}
                if row:
                    run.log({"step": step, **row})
                if step % exp.checkpoint_interval == 0 or step == exp.steps or stop.signum:
                    run.save(step)
            if step % exp.log_interval == 0 or step == exp.steps:
                shown = scalar_losses(per_run[0])
                bar.set_postfix({k: f"{v:.3g}" for k, v in shown.items() if k.startswith("loss")})
            bar.update(1)
            if stop.signum:
                bar.write(f"signal {stop.signum}: checkpoint written at step {step}; exiting")
                raise SystemExit(128 + stop.signum)
            if exp.fail_at_step == step:
                raise SimulatedFailure(f"experiment.fail_at_step={step}: simulated crash")
