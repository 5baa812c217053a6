"""Paired comparisons (ftlkit.analysis.paired): the exact tests against scipy and by hand, Holm, the fallback."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from ftlkit import analysis as A
from ftlkit.analysis import paired


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def test_the_sign_flip_test_is_scipys_exact_permutation_test():
    rng = np.random.default_rng(0)
    for n in range(2, 13):
        d = rng.normal(0.7, 1.0, size=n)
        exact = stats.permutation_test((d,), _mean, permutation_type="samples", n_resamples=np.inf, vectorized=True)
        assert A.sign_flip_p(d) == pytest.approx(exact.pvalue, abs=1e-12), n
    batch = rng.normal(0.5, 1.0, size=(7, 5))  # a batch of 7 studies of 5 seeds: one p each
    assert A.sign_flip_p(batch).tolist() == pytest.approx([float(A.sign_flip_p(row)) for row in batch])
    d = rng.normal(0.3, 1.0, size=13)  # above EXACT_PATTERNS: the same distribution taken as normal
    exact = stats.permutation_test((d,), _mean, permutation_type="samples", n_resamples=np.inf, vectorized=True)
    assert A.sign_flip_p(d) == pytest.approx(exact.pvalue, abs=0.02)


def test_the_sign_flip_test_by_hand():
    assert A.sign_flip_p([1.0, 2.0, 3.0]) == 0.25 == A.sign_flip_floor(3)  # all of one sign: 2 of 8 patterns
    # 3, 1, -1, 2, 4 sum to 9; at or above 9: as they are, the -1 flipped (11), the 1 and the -1 flipped (9):
    # 3 of 32, and as many at or below -9
    assert A.sign_flip_p([3.0, 1.0, -1.0, 2.0, 4.0]) == 6 / 32
    assert A.sign_flip_p([1.0, -1.0]) == 1.0 and A.sign_flip_p(np.zeros(4)) == 1.0
    assert A.sign_flip_floor(5) == 0.0625 and A.sign_flip_floor(8) == 2 / 256 and A.sign_flip_floor(1) == 1.0


def test_the_unpaired_permutation_test():
    assert A.permutation_p([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == 2 / 20 == A.permutation_floor(3, 3)
    rng = np.random.default_rng(1)
    for n, m in ((3, 5), (2, 4), (5, 5), (6, 6)):
        x, y = rng.normal(size=n), rng.normal(1.0, size=m)
        exact = stats.permutation_test(
            (x, y),
            lambda a, b, axis=-1: a.mean(axis) - b.mean(axis),
            permutation_type="independent",
            n_resamples=np.inf,
            vectorized=True,
        )
        assert A.permutation_p(x, y) == pytest.approx(exact.pvalue, abs=1e-12), (n, m)


def test_holm_by_hand():
    # sorted 0.01, 0.03, 0.04: 3 x 0.01, then max(0.03, 2 x 0.03), then max(0.06, 1 x 0.04)
    assert A.holm([0.01, 0.04, 0.03]).tolist() == pytest.approx([0.03, 0.06, 0.06])
    adjusted = A.holm([0.5, math.nan, 0.01])
    assert adjusted[0] == 0.5 and math.isnan(adjusted[1]) and adjusted[2] == pytest.approx(0.02)  # a family of 2


def test_compare_pairs_the_seeds_both_ran():
    x = pd.Series({0: 10.0, 1: 12.0, 2: 14.0, 3: 99.0})  # seed 3 has no partner: left out
    y = pd.Series({0: 9.0, 1: 10.0, 2: 11.0})
    c = A.compare(x, y)  # differences 1, 2, 3
    half = stats.t.ppf(0.975, 2) * 1.0 / math.sqrt(3)
    assert (c["test"], c["seeds"], c["n"], c["difference"], c["difference_sd"]) == (
        "paired sign-flip",
        "0 1 2",
        3,
        2.0,
        1.0,
    )
    assert (c["difference_low"], c["difference_high"]) == pytest.approx((2 - half, 2 + half))
    assert (c["p"], c["p_floor"], c["mean"], c["mean_against"]) == (0.25, 0.25, 12.0, 10.0)


def test_compare_falls_back_to_the_unpaired_test_where_no_seed_matches():
    x, y = pd.Series({3: 5.0, 4: 6.0, 5: 9.0}), pd.Series({0: 1.0, 1: 2.0, 2: 2.5, 7: 3.0})
    c = A.compare(x, y)
    welch = stats.ttest_ind([5.0, 6.0, 9.0], [1.0, 2.0, 2.5, 3.0], equal_var=False).confidence_interval(0.95)
    assert (c["test"], c["seeds"], c["n"], c["n_against"]) == ("unpaired permutation", "3 4 5 against 0 1 2 7", 3, 4)
    assert (c["difference_low"], c["difference_high"]) == pytest.approx((welch.low, welch.high))
    assert c["p"] == 2 / 35 == c["p_floor"] and math.isnan(c["difference_sd"])  # every x above every y


def test_the_t_interval_is_scipys():
    rng = np.random.default_rng(2)
    values = rng.normal(size=(3, 4))
    low, high = A.t_interval(values)  # one interval per row
    for row, lo, hi in zip(values, low, high):
        ci = stats.ttest_1samp(row, 0.0).confidence_interval(0.95)
        assert (lo, hi) == pytest.approx((ci.low, ci.high))
    assert all(math.isnan(v) for v in A.t_interval([1.0]))
    assert paired.ALPHA == 0.05
