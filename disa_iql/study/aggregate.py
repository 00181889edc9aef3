"""Aggregates over a study's cells, rliable's metrics (Agarwal et al. 2021): the interquartile
mean of each algorithm's scores over all cells and the probability of improvement over a
reference, with stratified bootstrap 95% CIs as rliable's: seeds resampled within each cell,
independently per algorithm (the resampling here; ``rliable.library`` imports absl, whose
logging handler keeps the stderr of its import and broke the in-process CLI tests)."""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from disa_iql.study.records import CellRuns
from disa_iql.study.render import md_table
from disa_iql.study.results import Results
from disa_iql.study.spec import Metric

#: most resamples of the aggregate (a Python loop over them): rliable's own bootstrap took over
#: 5 min per quality report here with the engine's 10 000
MAX_REPS = 2000


def score_matrices(
    r: Results, cells: dict[tuple[str, Hashable, Hashable], CellRuns | None], metric: Metric
) -> dict[str, np.ndarray]:
    """``label -> scores [seeds, strata]`` over the strata (``cells`` keys after the label)
    where every label with runs has ``metric`` for the same number (>= 2) of seeds."""
    values = {k: r.values(c, metric) for k, c in cells.items()}
    labels = list(dict.fromkeys(k[0] for k, v in values.items() if v.size))  # those with runs
    strata = list(dict.fromkeys(k[1:] for k in cells))
    sizes = {s: {len(values.get((a, *s), ())) for a in labels} for s in strata}
    full = [s for s in strata if len(sizes[s]) == 1 and min(sizes[s]) >= 2]
    return {a: np.stack([values[(a, *s)] for s in full], axis=1) for a in labels} if full else {}


def aggregate_table(
    r: Results,
    cells: dict[tuple[str, Hashable, Hashable], CellRuns | None],
    metric: Metric,
    reference: str,
) -> list[str]:
    """Markdown: per label, IQM of ``metric`` and P(label > ``reference``), 95% CIs from
    ``min(r.samples, MAX_REPS)`` stratified bootstrap resamples."""
    from rliable import metrics

    scores = score_matrices(r, cells, metric)
    if not scores:
        return ["## Aggregate", "", "No stratum has every algorithm with two or more seeds.", ""]
    reps, rng = min(r.samples, MAX_REPS), np.random.default_rng(0)  # a fixed aggregate

    def resample(x: np.ndarray) -> np.ndarray:  # [reps, seeds, strata]: seeds within each
        idx = rng.integers(x.shape[0], size=(reps, *x.shape))
        return np.take_along_axis(x[None].repeat(reps, 0), idx, axis=1)

    def estimate(f, *xs: np.ndarray) -> tuple[float, np.ndarray]:
        boot = [f(*(b[k] for b in map(resample, xs))) for k in range(reps)]
        return float(f(*xs)), np.percentile(boot, [2.5, 97.5])

    iqm = {a: estimate(metrics.aggregate_iqm, s) for a, s in scores.items()}
    poi = {
        a: estimate(metrics.probability_of_improvement, s, scores[reference])
        for a, s in scores.items()
        if a != reference
    }
    iqm, iqm_ci = {a: v[0] for a, v in iqm.items()}, {a: v[1] for a, v in iqm.items()}
    poi, poi_ci = {a: v[0] for a, v in poi.items()}, {a: v[1] for a, v in poi.items()}
    n_seeds, n_strata = next(iter(scores.values())).shape
    rows = [
        [
            a,
            f"{iqm[a]:.1f} [{iqm_ci[a][0]:.1f}, {iqm_ci[a][1]:.1f}]",
            "-" if a == reference else f"{poi[a]:.2f} [{poi_ci[a][0]:.2f}, {poi_ci[a][1]:.2f}]",
        ]
        for a in scores
    ]
    return [
        "## Aggregate (rliable)",
        "",
        f"Over the {n_strata} cells (task, quality) where every algorithm has {n_seeds} seeds: "
        f"interquartile mean of {metric.title} and the probability that a run of the row's "
        f"algorithm beats one of {reference} on a random cell, P(X > {reference}); stratified "
        f"bootstrap 95% CIs ({reps} resamples). P(X > {reference}) resolves where its CI "
        "excludes 0.5.",
        "",
        *md_table(["algorithm", f"IQM {metric.title}", f"P(X > {reference})"], rows),
        "",
    ]
