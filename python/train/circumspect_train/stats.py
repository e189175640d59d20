"""Confidence intervals for comparing camera policies: cluster and hierarchical bootstraps of
paired differences, and Holm's correction across several baselines.

Every policy is evaluated on the same episodes (scene, start view, queries), so a comparison
looks at the per-episode differences. Episodes are not independent: a batch of envs is
normalised together by batchnorm, so one batch's episodes share its luck. The bootstrap
therefore resamples whole batches (clusters), and with several training seeds it first
resamples seeds, then the batches within each (a hierarchical bootstrap). Intervals are
percentile intervals; the p-value is the two-sided bootstrap tail probability of a
difference of 0 or beyond. It does not compute anything that is not a mean difference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Comparison:
    """The mean of ``a − b`` with a bootstrap interval."""

    mean: float
    low: float
    high: float
    p_value: float
    """Two-sided: 2 · min(P*(diff ≤ 0), P*(diff ≥ 0)) over the bootstrap replicates, at most 1."""
    level: float
    """Coverage of [low, high] (0.95 unless a correction asked for more)."""

    def excludes_zero(self) -> bool:
        """Whether the interval lies wholly on one side of 0 (False for an undefined interval)."""
        return self.low > 0 or self.high < 0

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "low": self.low, "high": self.high, "p_value": self.p_value, "level": self.level}


def _summary(diffs: np.ndarray, point: float, level: float) -> Comparison:
    tail = (1 - level) / 2
    low, high = np.quantile(diffs, [tail, 1 - tail])
    p = min(1.0, 2 * min(float(np.mean(diffs <= 0)), float(np.mean(diffs >= 0))))
    return Comparison(float(point), float(low), float(high), p, level)


def cluster_bootstrap(
    a: np.ndarray,
    b: np.ndarray,
    clusters: np.ndarray,
    level: float = 0.95,
    replicates: int = 4000,
    seed: int = 0,
) -> Comparison:
    """Mean over episodes of ``a − b`` ([N] each, paired by episode) with a bootstrap interval
    that resamples the clusters (``clusters`` [N], e.g. each episode's batch) with replacement."""
    a, b, clusters = np.asarray(a, float), np.asarray(b, float), np.asarray(clusters)
    if a.shape != b.shape or a.shape != clusters.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(
            f"a, b and clusters must be equal-length 1-d arrays, got {a.shape}, {b.shape}, {clusters.shape}"
        )
    diff = a - b
    ids, inverse = np.unique(clusters, return_inverse=True)
    if len(ids) < 2:  # one cluster says nothing about the spread between clusters
        return Comparison(float(diff.mean()), float("nan"), float("nan"), float("nan"), level)
    sums = np.bincount(inverse, weights=diff)
    counts = np.bincount(inverse).astype(float)
    rng = np.random.default_rng(seed)
    picks = rng.integers(len(ids), size=(replicates, len(ids)))
    boot = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    return _summary(boot, diff.mean(), level)


def hierarchical_bootstrap(
    a: list[np.ndarray],
    b: list[np.ndarray],
    clusters: list[np.ndarray],
    level: float = 0.95,
    replicates: int = 4000,
    seed: int = 0,
) -> Comparison:
    """Like :func:`cluster_bootstrap` over several training seeds (one list entry each): each
    replicate resamples the seeds, then the clusters within each resampled seed. The point
    estimate is the mean over seeds of each seed's mean difference."""
    if not (len(a) == len(b) == len(clusters)) or not a:
        raise ValueError("a, b and clusters need one entry per seed, at least one")
    rng = np.random.default_rng(seed)
    per_seed = []
    for x, y, c in zip(a, b, clusters, strict=True):
        diff = np.asarray(x, float) - np.asarray(y, float)
        ids, inverse = np.unique(np.asarray(c), return_inverse=True)
        per_seed.append((np.bincount(inverse, weights=diff), np.bincount(inverse).astype(float), diff.mean()))
    n_seeds = len(per_seed)
    boot = np.empty(replicates)
    for r in range(replicates):
        means = []
        for s in rng.integers(n_seeds, size=n_seeds):
            sums, counts, _ = per_seed[s]
            pick = rng.integers(len(sums), size=len(sums))
            means.append(sums[pick].sum() / counts[pick].sum())
        boot[r] = np.mean(means)
    return _summary(boot, float(np.mean([m for _, _, m in per_seed])), level)


def holm(p_values: dict[str, float], alpha: float = 0.05) -> dict[str, dict[str, float | bool]]:
    """Holm's step-down correction: for each hypothesis its adjusted p-value, whether it is
    rejected at family-wise level ``alpha``, and the interval level that matches its step
    (1 − alpha / (m − rank)), at which its interval should be read. An undefined p-value
    (NaN: too few clusters) sorts last and is never rejected."""
    order = sorted(p_values, key=lambda k: (np.isnan(p_values[k]), p_values[k]))
    m = len(order)
    result: dict[str, dict[str, float | bool]] = {}
    running = 0.0
    still_rejecting = True
    for rank, key in enumerate(order):
        adjusted = min(1.0, (m - rank) * p_values[key])
        running = max(running, adjusted)
        still_rejecting = still_rejecting and bool(p_values[key] <= alpha / (m - rank))
        result[key] = {"p_adjusted": running, "rejected": still_rejecting, "level": 1 - alpha / (m - rank)}
    return result
