"""How often a 95% interval of a mean over 3 to 5 seeds holds the true mean: many small samples from a known
distribution. The percentile bootstrap (intervals.interval, the tables' method before the t interval) covers
far less than 95% at these n; the t interval, the tables' method now, is near its nominal level."""

import numpy as np
import pytest

from ftlkit import analysis as A

TRUE_MEAN = 3.0  # of the normal samples below (sd 2)


def coverage(low, high) -> float:
    return float(np.mean((np.asarray(low) <= TRUE_MEAN) & (TRUE_MEAN <= np.asarray(high))))


@pytest.mark.parametrize("n, at_most", [(3, 0.85), (5, 0.90)])
def test_the_percentile_bootstrap_undercovers_at_a_few_seeds(n, at_most):
    samples = np.random.default_rng(n).normal(TRUE_MEAN, 2.0, size=(400, n))  # 400 studies of n seeds
    bounds = [A.interval([sample], A.STATISTICS["mean"], n_boot=400, seed=k) for k, sample in enumerate(samples)]
    measured = coverage(*zip(*bounds))
    # about 0.75 at 3 seeds, 0.85 at 5 (400 studies: a standard error of about 0.02)
    assert 0.6 <= measured <= at_most, measured


@pytest.mark.parametrize("n", [3, 4, 5])
def test_the_t_interval_covers_near_its_nominal_95_percent(n):
    samples = np.random.default_rng(10 + n).normal(TRUE_MEAN, 2.0, size=(4000, n))
    measured = coverage(*A.t_interval(samples))
    assert 0.93 <= measured <= 0.97, measured  # exact for normal data; 4000 studies: a standard error of 0.003
