"""The training loop shared by every algorithm: sample, update, log, evaluate, checkpoint."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from tensordict import TensorDictBase
from torchrl.data import ReplayBuffer
from tqdm import tqdm

from disa_iql.algorithms import Algorithm
from disa_iql.signals import GracefulStop

Row = dict[str, Any]


class SimulatedFailure(RuntimeError):
    """Raised by ``experiment.fail_at_step`` (tests of crash and resume)."""


def scalar_losses(out: TensorDictBase) -> Row:
    """The scalar entries of a loss output (``loss_*``, ``alpha``, ``penalty``...) as floats."""
    return {k: float(v) for k, v in out.items() if v.numel() == 1}


def train_loop(
    algo: Algorithm,
    buffer: ReplayBuffer,
    experiment: Any,
    start_step: int,
    evaluate: Callable[[int], dict[str, float]],
    log: Callable[[Row], None],
    save: Callable[[int], None],
) -> None:
    """Run gradient steps ``start_step + 1 .. experiment.steps``.

    Args:
        experiment: the ``experiment`` config (steps, intervals, goal counts).
        evaluate: ``n_goals -> metrics`` of the current policy.
        log: receives a row ``{"step", losses..., "eval_<metric>"...}`` at every log or
            evaluation step.
        save: writes a checkpoint after the given step (every ``checkpoint_interval``, at the
            last step, and when a stop signal arrived).
    """
    exp = experiment
    bar = tqdm(total=exp.steps, initial=start_step, disable=not exp.progress, desc=algo.name)
    with GracefulStop() as stop, bar:
        for step in range(start_step + 1, exp.steps + 1):
            out = algo.update(buffer.sample())
            row: Row = {}
            if step % exp.log_interval == 0 or step == exp.steps:
                row |= scalar_losses(out)
                bar.set_postfix({k: f"{v:.3g}" for k, v in row.items() if k.startswith("loss")})
            if step % exp.eval_interval == 0:
                metrics = evaluate(exp.eval_goals)
                row |= {f"eval_{k}": v for k, v in metrics.items()}
            if row:
                log({"step": step, **row})
            bar.update(1)
            if step % exp.checkpoint_interval == 0 or step == exp.steps or stop.signum:
                save(step)
            if stop.signum:
                bar.write(f"signal {stop.signum}: checkpoint written at step {step}; exiting")
                raise SystemExit(128 + stop.signum)
            if exp.fail_at_step == step:
                raise SimulatedFailure(f"experiment.fail_at_step={step}: simulated crash")
