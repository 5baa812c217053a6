"""Comparisons of two conditions over their seeds: paired where the seeds match, unpaired where none do.

Transfer seed k and baseline seed k share the environment seed and the evaluation resets, so a
comparison is made on the per-seed differences of the seeds that both conditions ran:

    sign_flip_p(d)           exact two-sided sign-flip (permutation) test of mean(d) = 0: every one of the
                             2^n sign patterns; it cannot give p below sign_flip_floor(n) = 2 / 2^n
    permutation_p(x, y)      where no seed matches: the exact permutation test of mean(x) = mean(y) over
                             every split of the pooled runs; floor 2 / C(n + m, n)
    holm(p)                  Holm's step-down adjustment of a family of p values
    compare(x, y)            one comparison of two seed-indexed samples: test, seeds, difference, t interval, p

Above EXACT_PATTERNS sign patterns or splits, the same permutation distribution is taken as normal
(mean 0, its exact variance; Fisher-Pitman), where its discreteness no longer matters. Two-sided p
is twice the smaller one-sided p, capped at 1, as scipy.stats.permutation_test computes it (the
tests check the two against each other).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np
import pandas as pd
from scipy import stats

from ftlkit.analysis.intervals import CI, t_interval, welch_interval

EXACT_PATTERNS = 2**12  # sign patterns or splits enumerated exactly; above, the normal approximation
ALPHA = 0.05  # the level of every test, before Holm's correction
PAIRED, UNPAIRED = "paired sign-flip", "unpaired permutation"  # the tests, as the tables name them
_TOLERANCE = 100 * np.finfo(float).eps  # ties within rounding count as ties (scipy's own tolerance)


def sign_flip_floor(n: int) -> float:
    """The least two-sided p of the exact sign-flip test on n differences: 2 / 2^n (0.25 at 3, 0.0625 at 5)."""
    return min(1.0, 2.0 / 2**n)


def permutation_floor(n: int, m: int) -> float:
    """The least two-sided p of the exact permutation test of n runs against m: 2 / C(n + m, n)."""
    return min(1.0, 2.0 / math.comb(n + m, n))


def _two_sided(null: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """2 x the smaller one-sided p of observed [...] within its null distribution [..., k], capped at 1."""
    gamma = np.abs(_TOLERANCE * observed)[..., None]
    greater = (null >= observed[..., None] - gamma).mean(axis=-1)
    less = (null <= observed[..., None] + gamma).mean(axis=-1)
    return np.minimum(1.0, 2 * np.minimum(greater, less))


def _normal_p(observed: np.ndarray, variance: np.ndarray) -> np.ndarray:
    """Two-sided p of observed against a normal null of mean 0 and the given variance (1 where it is 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.abs(observed) / np.sqrt(variance)
    return np.where(variance > 0, 2 * stats.norm.sf(z), 1.0)


@functools.cache
def _signs(n: int) -> np.ndarray:
    """Every sign pattern of n differences: [2^n, n] of +-1."""
    bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
    return 1.0 - 2.0 * bits


def sign_flip_p(differences) -> np.ndarray:
    """Two-sided p of mean(d) = 0 against d's sign flips, d [..., n] -> [...]: exact (all 2^n patterns) up to
    EXACT_PATTERNS, the normal approximation of the same distribution (variance sum(d^2) / n^2) above."""
    d = np.asarray(differences, dtype=float)
    n = d.shape[-1]
    observed = d.mean(axis=-1)
    if 2**n > EXACT_PATTERNS:
        return _normal_p(observed, (d**2).sum(axis=-1) / n**2)
    signs = _signs(n)
    rows = d.reshape(-1, n)
    chunk = max(1, 2**22 // len(signs))  # [chunk, 2^n] floats at a time
    p = (
        np.concatenate(
            [
                _two_sided(rows[i : i + chunk] @ signs.T / n, observed.reshape(-1)[i : i + chunk])
                for i in range(0, len(rows), chunk)
            ]
        )
        if len(rows)
        else np.array([])
    )
    return p.reshape(observed.shape)


@functools.cache
def _splits(n: int, m: int) -> np.ndarray:
    """Every split of n + m runs into n and m: [C(n + m, n), n + m] weights 1/n (first group), -1/m (second)."""
    weights = np.full((math.comb(n + m, n), n + m), -1.0 / m)
    for row, chosen in enumerate(itertools.combinations(range(n + m), n)):
        weights[row, list(chosen)] = 1.0 / n
    return weights


def permutation_p(x, y) -> np.ndarray:
    """Two-sided p of mean(x) = mean(y) over every split of the pooled runs, x [..., n], y [..., m] -> [...]:
    exact up to EXACT_PATTERNS splits, the normal approximation of the same distribution above."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    n, m = x.shape[-1], y.shape[-1]
    pooled = np.concatenate([x, y], axis=-1)  # [..., N]
    observed = x.mean(axis=-1) - y.mean(axis=-1)
    if math.comb(n + m, n) > EXACT_PATTERNS:
        total = n + m
        return _normal_p(observed, pooled.var(axis=-1) * total**2 / (n * m * (total - 1)))
    weights = _splits(n, m)
    rows = pooled.reshape(-1, n + m)
    return _two_sided(rows @ weights.T, observed.reshape(-1)).reshape(observed.shape)


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjustment of a family of p values (NaN left out of the family, and kept NaN)."""
    p = np.asarray(pvalues, dtype=float)
    adjusted = np.full(p.shape, np.nan)
    known = np.flatnonzero(~np.isnan(p))
    order = known[np.argsort(p[known], kind="stable")]
    steps = (len(order) - np.arange(len(order))) * p[order]  # (m - i) p_(i), i from 0
    adjusted[order] = np.minimum(1.0, np.maximum.accumulate(steps))
    return adjusted


def compare(x: pd.Series, y: pd.Series, ci: float = CI) -> dict:
    """One comparison of x against y, each a metric indexed by seed: paired on the seeds both hold, or, where
    none match, unpaired over all of each. Returns test, seeds (the seeds used; "x's against y's" if unpaired),
    n and n_against (the runs used of each), difference (mean of x minus mean of y), its interval (t on the
    paired differences, Welch's t if unpaired), difference_sd (the paired differences' sd), p, p_floor (the
    least p the exact test can give), and each side's mean and sd over the runs used."""
    x, y = x.dropna(), y.dropna()
    shared = sorted(set(x.index) & set(y.index))
    if shared:
        xs, ys = x.loc[shared].to_numpy(float), y.loc[shared].to_numpy(float)
        d = xs - ys
        low, high = map(float, t_interval(d, ci))
        exact = 2 ** len(d) <= EXACT_PATTERNS
        row = {
            "test": PAIRED if exact else f"{PAIRED} (normal approx.)",
            "seeds": " ".join(map(str, shared)),
            "n": len(d),
            "n_against": len(d),
            "difference": float(d.mean()),
            "difference_low": float(low),
            "difference_high": float(high),
            "difference_sd": float(d.std(ddof=1)) if len(d) > 1 else math.nan,
            "p": float(sign_flip_p(d)) if len(d) > 1 else math.nan,
            "p_floor": sign_flip_floor(len(d)) if exact else math.nan,
        }
    else:
        xs, ys = x.sort_index().to_numpy(float), y.sort_index().to_numpy(float)
        low, high = welch_interval(xs, ys, ci)
        exact = math.comb(len(xs) + len(ys), len(xs)) <= EXACT_PATTERNS
        usable = len(xs) > 0 and len(ys) > 0 and len(xs) + len(ys) > 2
        row = {
            "test": UNPAIRED if exact else f"{UNPAIRED} (normal approx.)",
            "seeds": f"{_seeds(x)} against {_seeds(y)}",
            "n": len(xs),
            "n_against": len(ys),
            "difference": float(xs.mean() - ys.mean()) if usable else math.nan,
            "difference_low": float(low),
            "difference_high": float(high),
            "difference_sd": math.nan,
            "p": float(permutation_p(xs, ys)) if usable else math.nan,
            "p_floor": permutation_floor(len(xs), len(ys)) if usable and exact else math.nan,
        }
    row.update(
        mean=float(np.mean(xs)) if len(xs) else math.nan,
        sd=_sd(xs),
        mean_against=float(np.mean(ys)) if len(ys) else math.nan,
        sd_against=_sd(ys),
    )
    return row


def _seeds(sample: pd.Series) -> str:
    return " ".join(map(str, sorted(sample.index)))


def _sd(values: np.ndarray) -> float:
    return float(np.std(values, ddof=1)) if len(values) > 1 else math.nan
