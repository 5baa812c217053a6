"""Per-run metrics: one row per (run, task) with the run columns."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from ftlkit import paper
from ftlkit.analysis.load import RUN_COLUMNS, check_evals
from ftlkit.errors import ConfigError

METRICS = ("overall", "final")


def per_run_metric(evals: pd.DataFrame, name: str, fn: Callable[[pd.DataFrame], float]) -> pd.DataFrame:
    """fn applied to each (run, task) curve sorted by step; one row per (run, task) with the run columns."""
    check_evals(evals)
    values = {key: fn(curve.sort_values("step")) for key, curve in evals.groupby(["run", "task"], sort=False)}
    meta = evals.drop_duplicates(["run", "task"])[RUN_COLUMNS + ["task"]].reset_index(drop=True)
    return meta.assign(**{name: [values[key] for key in zip(meta["run"], meta["task"])]})


def mean_return(curve: pd.DataFrame) -> float:
    """Mean evaluation return of a curve."""
    return float(curve["return"].mean())


def _final_rows(evals: pd.DataFrame, window: float) -> pd.DataFrame:
    """The evaluations in each run's final window: boundary > last boundary - window, where an evaluation's
    boundary is its step floored to its run's eval_every (as the curves count it), so that every seed's
    window holds the same number of evaluations."""
    if not window > 0:
        raise ConfigError(f"window must be > 0 environment steps, got {window}")
    boundary = pd.Series(boundary_steps(evals), index=evals.index)
    last = boundary.groupby([evals["run"], evals["task"]]).transform("max")
    return evals[boundary > last - window]


def metric_rows(evals: pd.DataFrame, metric: str, window: float) -> pd.DataFrame:
    """The evaluations that enter a table metric ('overall': all; 'final': the final window)."""
    if metric not in METRICS:
        raise ConfigError(f"metric must be one of {METRICS}, got {metric!r}")
    return evals if metric == "overall" else _final_rows(evals, window)


def overall_performance(evals: pd.DataFrame) -> pd.DataFrame:
    """Per run: mean of all its evaluation returns, column 'overall'."""
    return per_run_metric(evals, "overall", mean_return)


def final_performance(evals: pd.DataFrame, window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """Per run: mean of the evaluations with step > last step - window, column 'final'."""
    return per_run_metric(_final_rows(evals, window), "final", mean_return)


def _baseline_mean(per_run: pd.DataFrame, column: str) -> np.ndarray:
    """For each row, the mean of `column` over the baseline runs with its task, budget and profile."""
    keys = ["task", "steps", "profile"]
    baselines = per_run[per_run["kind"] == "baseline"]
    means = baselines.groupby(keys, dropna=False)[column].mean().rename("_baseline").reset_index()
    return per_run[keys].merge(means, on=keys, how="left")["_baseline"].to_numpy()


def jumpstart(evals: pd.DataFrame, first_k: int = 1) -> pd.DataFrame:
    """Per run: 'jumpstart_return' = mean of the first k evaluations; 'jumpstart' = that minus the baseline's."""
    if first_k < 1:
        raise ConfigError(f"first_k must be >= 1, got {first_k}")
    per_run = per_run_metric(evals, "jumpstart_return", lambda curve: float(curve["return"].iloc[:first_k].mean()))
    return per_run.assign(jumpstart=per_run["jumpstart_return"] - _baseline_mean(per_run, "jumpstart_return"))


def _normalised_auc(curve: pd.DataFrame) -> float:
    """Trapezoid area under return-vs-step divided by the step span (a lone point: its return)."""
    steps, returns = curve["step"].to_numpy(float), curve["return"].to_numpy(float)
    span = steps[-1] - steps[0]
    return float(np.trapezoid(returns, steps) / span) if span > 0 else float(returns.mean())


def area_under_curve(evals: pd.DataFrame) -> pd.DataFrame:
    """Per run: normalised trapezoid area under the evaluation curve, column 'auc' (return units)."""
    return per_run_metric(evals, "auc", _normalised_auc)


def time_to_threshold(evals: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """Per run: first step whose evaluation return is >= threshold, column 'time_to_threshold' (NaN if never)."""

    def first_hit(curve: pd.DataFrame) -> float:
        hits = curve["step"][curve["return"] >= threshold]
        return float(hits.iloc[0]) if len(hits) else math.nan

    return per_run_metric(evals, "time_to_threshold", first_hit)


def boundary_steps(evals: pd.DataFrame) -> np.ndarray:
    """Each evaluation's step floored to a multiple of its run's eval_every (the step itself if unknown)."""
    steps = evals["step"].to_numpy(float)
    every = evals["eval_every"].to_numpy(float)
    known = ~np.isnan(every)
    steps[known] = np.floor(steps[known] / every[known]) * every[known]
    return steps.astype(int)
