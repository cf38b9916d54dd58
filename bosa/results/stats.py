"""The statistics of a report: aggregates over tasks, their bootstrap CIs, mean learning curves.

The aggregates follow Agarwal et al., "Deep RL at the edge of the statistical precipice" (2021):
the interquartile mean (IQM), the optimality gap and the probability of improvement, each with a
95% stratified bootstrap CI (a replicate resamples each task's seeds with replacement and keeps
every task). The bootstrap draws from a fixed seed, so a report is reproducible.

`rliable` computes the same statistics but is not used: rliable 1.2.0 installs next to numpy
2.4.6 yet fails to import (its dependency arch 7.2.0 breaks on pandas 3), and it pulls pandas,
seaborn, statsmodels and arch for what `bootstrap` does in a few lines of numpy.
"""

from __future__ import annotations

import numpy as np

THRESHOLD = 100.0  # the optimality gap's target: an expert's normalized score
REPS, SEED = 2000, 0  # bootstrap replicates and their fixed seed


def iqm(x: np.ndarray) -> float:
    """Mean of the middle half (scipy's trim_mean(x, 0.25))."""
    x, cut = np.sort(x), int(0.25 * len(x))
    return float(x[cut : len(x) - cut].mean())


def optimality_gap(x: np.ndarray) -> float:
    return float(np.mean(THRESHOLD - np.minimum(x, THRESHOLD)))


def improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) of one task's seeds, ties half (the Mann-Whitney U statistic over |X||Y|)."""
    return float(np.mean((x[:, None] > y[None]) + 0.5 * (x[:, None] == y[None])))


def bootstrap(metric, groups: list[tuple[np.ndarray, ...]], reps: int = REPS, seed: int = SEED) -> tuple[float, float, float]:
    """(point estimate, 95% CI) of `metric(groups)`; `groups` holds per task the seeds' scores of
    each run compared. Stratified: a replicate resamples each array's seeds with replacement."""
    rng = np.random.default_rng(seed)
    draw = lambda a: a[rng.integers(len(a), size=len(a))]
    replicates = [metric([tuple(draw(a) for a in g) for g in groups]) for _ in range(reps)]
    lo, hi = np.percentile(replicates, [2.5, 97.5])
    return metric(groups), float(lo), float(hi)


def t_interval(d: np.ndarray, level: float = 0.95) -> tuple[float, float, float] | None:
    """(mean, CI) of paired differences by Student's t with n − 1 degrees of freedom; None below
    n = 2. At 3 seeds a percentile bootstrap returns about the range of the differences (its
    coverage near 75%); the t interval keeps its level wherever the differences are near normal."""
    from scipy.stats import t

    n = len(d)
    if n < 2:
        return None
    half = float(t.ppf(0.5 + level / 2, n - 1) * d.std(ddof=1) / np.sqrt(n))
    return float(d.mean()), float(d.mean()) - half, float(d.mean()) + half


def mean_curve(seeds: list[list[dict]]) -> list[dict]:
    """The seeds' normalized score, mean and std (population), at the steps every one of them has
    reached; `seeds` holds each seed's evaluations (rows of evals.csv)."""
    per_seed = [{int(e["step"]): e["normalized_mean"] for e in evals} for evals in seeds]
    if not per_seed:
        return []
    steps = sorted(set.intersection(*(set(s) for s in per_seed)))
    values = np.array([[s[t] for t in steps] for s in per_seed])
    return [{"step": t, "normalized_mean": m, "normalized_std": sd} for t, m, sd in zip(steps, values.mean(0), values.std(0))]
