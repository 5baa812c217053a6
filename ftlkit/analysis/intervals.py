"""Interval estimates (t intervals; scipy.stats.bootstrap) and the aggregate statistics of Agarwal et al. (2021).

A mean over a condition's 3 to 5 seeds gets a t interval (t_interval): a percentile bootstrap of so
few values covers the true mean far less often than its nominal 95% (about 75% at 3 seeds, 85% at 5
for normal data; tests/analysis/test_analysis_coverage.py measures both), because it never reaches
beyond the sample's own range. The bootstrap (interval) stays for what has no t interval: the
interquartile mean and rliable's aggregates across targets; the tables name the method of each.

rliable (Agarwal et al., 2021) is the reference for these estimates, but it does not install
cleanly here: it requires arch < 8, and arch 7 fails to import with pandas 3. scipy.stats.bootstrap
does the same job: given several samples it resamples each on its own, which is rliable's
stratified bootstrap (runs resampled within each task, or within each condition).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from scipy import stats

from ftlkit.errors import ConfigError

CI = 0.95  # confidence level of every interval
T_METHOD, BOOTSTRAP_METHOD = "t", "percentile bootstrap"  # the interval methods, as the tables name them


def iqm(values: Sequence[float] | np.ndarray, axis: int | None = None):
    """Interquartile mean: the mean of the middle 50% (scipy.stats.trim_mean(values, 0.25))."""
    return stats.trim_mean(np.asarray(values, dtype=float), 0.25, axis=axis)


def _mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(values, axis=axis)


STATISTICS = {"mean": _mean, "iqm": iqm}  # across-seed statistics of transfer_metrics_table, by name


def interval(
    samples: Sequence[Sequence[float] | np.ndarray],
    statistic: Callable,
    n_boot: int = 10_000,
    seed: int = 0,
    ci: float = CI,
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of statistic(*samples, axis=-1), each sample resampled on its own (stratified).

    Seeded: the same samples give the same interval. A sample of fewer than two values has
    no interval (NaN). statistic may return several values (then low and high are arrays).
    """
    if n_boot < 1:
        raise ConfigError(f"n_boot must be >= 1, got {n_boot}")
    if not 0 < ci < 1:
        raise ConfigError(f"ci must be in (0, 1), got {ci}")
    arrays = tuple(np.asarray(s, dtype=float) for s in samples)
    if not arrays or any(s.ndim != 1 for s in arrays):
        raise ConfigError("samples must be one or more 1-D sequences")
    if min(s.size for s in arrays) < 2:
        shape = np.shape(statistic(*arrays, axis=-1))
        return np.full(shape, np.nan), np.full(shape, np.nan)
    result = stats.bootstrap(
        arrays,
        statistic,
        n_resamples=n_boot,
        confidence_level=ci,
        method="percentile",
        vectorized=True,
        rng=np.random.default_rng(seed),
    )
    return result.confidence_interval.low, result.confidence_interval.high


def t_interval(values, ci: float = CI) -> tuple[np.ndarray, np.ndarray]:
    """Student's t interval of the mean of values [..., n] (NaN below two values or for a nonfinite sd)."""
    values = np.asarray(values, dtype=float)
    n = values.shape[-1]
    if n < 2:
        nan = np.full(values.shape[:-1], np.nan)
        return nan, nan
    half = stats.t.ppf(0.5 + ci / 2, n - 1) * values.std(axis=-1, ddof=1) / np.sqrt(n)
    mean = values.mean(axis=-1)
    return mean - half, mean + half


def welch_interval(x, y, ci: float = CI) -> tuple[float, float]:
    """Welch's t interval of mean(x) - mean(y) for two independent samples (NaN where either has one value)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if len(x) < 2 or len(y) < 2:
        return math.nan, math.nan
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    if vx + vy == 0:
        return float(x.mean() - y.mean()), float(x.mean() - y.mean())
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    half = stats.t.ppf(0.5 + ci / 2, df) * math.sqrt(vx + vy)
    return float(x.mean() - y.mean() - half), float(x.mean() - y.mean() + half)


def probability_of_improvement(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of a run of X and a run of Y (rliable's definition)."""
    x, y = np.moveaxis(x, axis, -1)[..., :, None], np.moveaxis(y, axis, -1)[..., None, :]  # [..., n, 1], [..., 1, m]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def mean_poi(*pairs: np.ndarray, axis: int = -1) -> np.ndarray:
    """The mean over tasks of probability_of_improvement; pairs = x_1, y_1, x_2, y_2, ..."""
    return np.mean([probability_of_improvement(x, y, axis) for x, y in zip(pairs[::2], pairs[1::2])], axis=0)


def pooled_iqm(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
    """IQM of all runs of all tasks together."""
    return iqm(np.concatenate([np.moveaxis(s, axis, -1) for s in samples], axis=-1), axis=-1)


def fraction_above(taus: np.ndarray):
    """statistic(*samples): per tau, the fraction of all runs with a score above it -> [len(taus), ...]."""

    def statistic(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        scores = np.concatenate([np.moveaxis(s, axis, -1) for s in samples], axis=-1)  # [..., runs]
        return np.stack([(scores > tau).mean(axis=-1) for tau in taus])

    return statistic
