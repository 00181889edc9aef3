"""The training loop shared by every algorithm: sample, update, log, evaluate, checkpoint.

At every log, evaluation and checkpoint step, before anything of it is logged, evaluated or
saved, the loop checks each run for divergence (:func:`check_diverged`): a non-finite loss
term, a ``loss_*`` beyond ``experiment.max_loss`` or a non-finite tensor of its state stops
training with a :class:`Diverged` error, so the last checkpoint written stays the last good
one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from tensordict import TensorDictBase
from tqdm import tqdm

from disa_iql.algorithms import Algorithm
from disa_iql.errors import UserError
from disa_iql.signals import GracefulStop

Row = dict[str, Any]


class SimulatedFailure(RuntimeError):
    """Raised by ``experiment.fail_at_step`` (tests of crash and resume)."""


class Diverged(UserError):
    """Training diverged (a non-finite or too large loss, a non-finite parameter); names the
    step, the loss and the learning rates."""


def scalar_losses(out: TensorDictBase) -> Row:
    """The scalar entries of a loss output (``loss_*``, ``alpha``, ``penalty``...) as floats."""
    return {k: float(v) for k, v in out.items() if v.numel() == 1}


class RunHooks(Protocol):
    """What the loop calls on each run it trains (:class:`~disa_iql.train.seed_run.SeedRun`)."""

    algo: Algorithm  # the run's own algorithm (a member's views, when stacked)

    @property
    def name(self) -> str:
        """The run's name, for messages."""

    def eval_metrics(self, n_goals: int) -> dict[str, float]:
        """The metrics of the run's current policy on ``n_goals`` goals."""

    def log(self, row: Row) -> None:
        """Receives ``{"step", losses..., "eval_<metric>"...}`` at every log or eval step."""

    def save(self, step: int) -> None:
        """Write a checkpoint after ``step``."""


def divergence(losses: Row, max_loss: float) -> str | None:
    """``"<key> = <value>"`` of the first non-finite entry of ``losses``, or of a ``loss_*``
    beyond ``max_loss`` in magnitude; ``None`` when every entry is fine."""
    for key, value in losses.items():
        if not math.isfinite(value):
            return f"{key} = {value}"
    for key, value in losses.items():
        if key.startswith("loss") and abs(value) > max_loss:
            return (
                f"{key} = {value:.3g} is beyond experiment.max_loss={max_loss:g} (raise "
                "it to let the run go on)"
            )
    return None


def learning_rates(algo: Algorithm) -> str:
    """``learning rates <group> <rate>, ...`` of ``algo``'s optimiser."""
    groups = algo.optimizer.param_groups
    rates = ", ".join(f"{g.get('name', i)} {g['lr']:g}" for i, g in enumerate(groups))
    return f"learning rates {rates}"


def check_diverged(
    step: int,
    algo: Algorithm,
    runs: Sequence[RunHooks],
    losses: Sequence[Row],
    max_loss: float,
    last_saved: int | None,
) -> None:
    """Raise :class:`Diverged` when a run's ``losses`` at ``step`` (:func:`divergence`) or its
    state (:meth:`~disa_iql.algorithms.Algorithm.state_finite`) went bad; ``last_saved``:
    the step of the last checkpoint written (``None``: none)."""
    for run, run_losses in zip(runs, losses, strict=True):
        found = divergence(run_losses, max_loss)
        if found is None and not run.algo.state_finite():
            found = "a network parameter is NaN or infinite"
        if found is None:
            continue
        kept = (
            "no checkpoint was written"
            if last_saved is None
            else f"its last checkpoint (step {last_saved}) is kept as latest.pt"
        )
        raise Diverged(
            f"training of {run.name} diverged at step {step}: {found}; {learning_rates(algo)}; "
            f"nothing of this state was saved, {kept}; lower experiment.learning_rate (or the "
            "algo.lr_* keys), then retrain in a new run directory"
        )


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
    last_saved = start_step or None
    bar = tqdm(total=exp.steps, initial=start_step, disable=not exp.progress, desc=algo.name)
    with GracefulStop() as stop, bar:
        for step in range(start_step + 1, exp.steps + 1):
            out = algo.update(sample())
            per_run = out.unbind(0) if out.batch_dims else (out,)
            log = step % exp.log_interval == 0 or step == exp.steps
            save = step % exp.checkpoint_interval == 0 or step == exp.steps or bool(stop.signum)
            evaluate = step % exp.eval_interval == 0
            losses = [scalar_losses(o) for o in per_run] if log or save or evaluate else []
            if losses:
                check_diverged(step, algo, runs, losses, exp.max_loss, last_saved)
            for index, run in enumerate(runs):
                row: Row = dict(losses[index]) if log else {}
                if evaluate:
                    metrics = run.eval_metrics(exp.eval_goals)
                    row |= {f"eval_{k}": v for k, v in metrics.items()}
                if row:
                    run.log({"step": step, **row})
                if save:
                    run.save(step)
            if save:
                last_saved = step
            if log:
                shown = losses[0]
                bar.set_postfix({k: f"{v:.3g}" for k, v in shown.items() if k.startswith("loss")})
            bar.update(1)
            if stop.signum:
                bar.write(f"signal {stop.signum}: checkpoint written at step {step}; exiting")
                raise SystemExit(128 + stop.signum)
            if exp.fail_at_step == step:
                raise SimulatedFailure(f"experiment.fail_at_step={step}: simulated crash")
