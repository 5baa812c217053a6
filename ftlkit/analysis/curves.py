"""Learning curves: each seed's curve, and the mean and std across seeds, at eval_every boundaries."""

from __future__ import annotations

import numpy as np
import pandas as pd

from ftlkit.analysis.conditions import CONDITION_COLUMNS, row_label, sort_conditions
from ftlkit.analysis.load import check_evals
from ftlkit.analysis.metrics import boundary_steps


def seed_curves(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (condition, run, step): the run's mean evaluation return, each evaluation at its eval_every boundary."""
    check_evals(evals)
    aligned = evals.assign(step=boundary_steps(evals))
    return aligned.groupby(CONDITION_COLUMNS + ["run", "step"], dropna=False, sort=False)["return"].mean().reset_index()


def learning_curves(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (condition, step): mean, std (ddof=1) and number of seeds; 'group' labels the condition.

    A run evaluates once its collection crosses an eval_every boundary, a few steps past it
    and not at the same step in every seed; each evaluation therefore counts at its boundary
    (step floored to a multiple of eval_every, when params.yaml gives it).
    """
    per_run = seed_curves(evals).set_index(CONDITION_COLUMNS + ["run", "step"])["return"]
    curves = (
        per_run.groupby(CONDITION_COLUMNS + ["step"], dropna=False, sort=False)
        .agg(mean="mean", std="std", n_seeds="size")
        .reset_index()
    )
    curves.insert(1, "group", [row_label(c) for c in curves[CONDITION_COLUMNS].to_dict("records")])
    return sort_conditions(curves, then=["step"])


def matches(column: pd.Series, value) -> np.ndarray:
    """column == value, with NaN equal to NaN."""
    return column.isna().to_numpy() if pd.isna(value) else (column == value).to_numpy()
