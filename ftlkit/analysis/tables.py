"""The paper's tables from our runs: per condition across seeds, and as 'mean ± std' strings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ftlkit import paper
from ftlkit.analysis.conditions import (
    CONDITION_COLUMNS,
    column_label,
    omega_label,
    ordered_columns,
    ordered_targets,
    row_label,
    sort_conditions,
)
from ftlkit.analysis.metrics import final_performance, mean_return, metric_rows, per_run_metric
from ftlkit.errors import ConfigError
from ftlkit.transfer.plans import DEFAULT_PLAN

TABLE_COLUMNS = [
    "target",
    "kind",
    "plan",
    "omega",
    "omega_dynamics",
    "n_sources",
    "column",
    "metric",
    "mean",
    "std",
    "pooled_std",
    "n_seeds",
    "steps",
    "profile",
    "source_tasks",
]


def condition_summary(evals: pd.DataFrame, metric: str = "overall", window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """Per condition: across-seed mean and sample std (ddof=1) of the per-run metric, pooled std, n_seeds."""
    rows_in = metric_rows(evals, metric, window)
    per_run = per_run_metric(rows_in, "value", mean_return)
    out = []
    for key, group in per_run.groupby(CONDITION_COLUMNS, dropna=False, sort=False):
        condition = dict(zip(CONDITION_COLUMNS, key))
        repeated = sorted(set(group["seed"][group["seed"].duplicated()]))
        if repeated:
            raise ConfigError(f"evals holds several runs with seed(s) {repeated} for {condition}; filter it first")
        pooled = rows_in[rows_in["run"].isin(group["run"]) & (rows_in["task"] == condition["task"])]["return"]
        out.append(
            {
                **condition,
                "label": row_label(condition),
                "metric": metric,
                "mean": group["value"].mean(),
                "std": group["value"].std(ddof=1),
                "pooled_std": float(np.std(pooled.to_numpy(float))),  # ddof=0, as np.std in the authors' script
                "n_seeds": len(group),
            }
        )
    return sort_conditions(pd.DataFrame(out))


def pooled_std(evals: pd.DataFrame, metric: str = "overall", window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """Per condition: the authors' std, np.std (ddof=0) of all evaluation returns of its seeds and time points."""
    return condition_summary(evals, metric, window)[CONDITION_COLUMNS + ["pooled_std"]]


def _table_cells(summary: pd.DataFrame, unique: list[str]) -> pd.DataFrame:
    """Baseline and transfer conditions as table cells, refusing two conditions in one cell."""
    cells = summary[summary["kind"].isin(["baseline", "transfer"])]
    cells = cells.assign(column=[column_label(k, n) for k, n in zip(cells["kind"], cells["n_sources"])])
    clashes = cells[cells.duplicated(unique, keep=False)]
    if len(clashes):
        cells_text = sorted(set(map(str, clashes[unique].itertuples(index=False, name=None))))
        raise ConfigError(
            f"several conditions fall in table cell(s) {cells_text} (they differ in source_tasks, "
            "omega_dynamics, steps or profile); filter evals first"
        )
    return cells[TABLE_COLUMNS].reset_index(drop=True)


def paper_table_numeric(
    evals: pd.DataFrame,
    omega: float,
    metric: str = "overall",
    window: float = paper.FINAL_WINDOW,
    plan: str = DEFAULT_PLAN,
) -> pd.DataFrame:
    """Long table behind the paper's omega tables: one row per (target, column) with mean, std, pooled_std, n_seeds.

    Transfer runs of this plan and omega form the 'n Tasks' columns, from-scratch runs the
    'Baseline' column. mean and std (sample std, ddof=1) are across seeds of the
    per-run metric; pooled_std is the authors' std (see the module docstring).
    """
    if not (isinstance(omega, (int, float)) and 0 <= omega <= 1):
        raise ConfigError(f"omega must be a number in [0, 1], got {omega!r}")
    summary = condition_summary(evals, metric, window)
    if summary.empty:
        return pd.DataFrame(columns=TABLE_COLUMNS)
    keep = (summary["kind"] == "baseline") | (
        (summary["kind"] == "transfer")
        & (summary["plan"] == plan)
        & np.isclose(summary["omega"].to_numpy(float), omega)
    )
    return _table_cells(summary[keep], ["target", "column"])


def omega_table_numeric(
    evals: pd.DataFrame,
    target: str,
    metric: str = "overall",
    window: float = paper.FINAL_WINDOW,
    plan: str = DEFAULT_PLAN,
) -> pd.DataFrame:
    """Long table behind an omega-sweep table: one row per (omega, column) of a target's plan, baseline omega NaN."""
    if target not in set(evals["target"]):
        raise ConfigError(f"target {target!r} has no runs in evals")
    summary = condition_summary(evals[evals["target"] == target], metric, window)
    keep = (summary["kind"] == "baseline") | ((summary["kind"] == "transfer") & (summary["plan"] == plan))
    return _table_cells(summary[keep], ["omega", "column"])


def format_number(value: float, decimals: int = 0, commas: bool = True) -> str:
    """A number rounded to `decimals` (with thousands commas); one that rounds to zero has no sign ('0', not '-0')."""
    text = f"{value:{',' if commas else ''}.{decimals}f}"
    return text.lstrip("-") if text.startswith("-") and not text.strip("-0.,") else text


def format_cell(mean: float, std: float, decimals: int = 0) -> str:
    """'mean ± std' rounded like the paper; just the mean if std is undefined (one seed), '' if no mean."""
    if pd.isna(mean):
        return ""
    if pd.isna(std):
        return format_number(mean, decimals, commas=False)
    return f"{format_number(mean, decimals, commas=False)} ± {format_number(std, decimals, commas=False)}"


def format_table(numeric: pd.DataFrame, rows: str = "target", std: str = "std", decimals: int = 0) -> pd.DataFrame:
    """Wide table of 'mean ± std' strings from a long table (ours or paper_reference).

    rows='target': targets (paper order) x '2 Tasks', '3 Tasks', '4 Tasks', 'Baseline'.
    rows='omega' (one target): omegas x 'n Tasks', plus a 'Baseline' row whose value,
    which depends on neither omega nor sources, is repeated in every column.
    std: 'std' (across seeds) or 'pooled_std' (the authors'); empty cells are ''.
    """
    if rows not in ("target", "omega"):
        raise ConfigError(f"rows must be 'target' or 'omega', got {rows!r}")
    if std not in numeric.columns:
        raise ConfigError(f"std must name a column of numeric ('std' or 'pooled_std'), got {std!r}")
    cells = numeric.assign(cell=[format_cell(m, s, decimals) for m, s in zip(numeric["mean"], numeric[std])])
    if rows == "target":
        wide = cells.pivot(index="target", columns="column", values="cell")
        wide = wide.reindex(index=ordered_targets(cells["target"]), columns=ordered_columns(cells["column"]))
    else:
        if cells["target"].nunique() > 1:
            raise ConfigError("rows='omega' needs a table of one target; filter numeric by target")
        transfer = cells[cells["column"] != "Baseline"]
        omegas = sorted(set(transfer["omega"]))
        transfer = transfer.assign(row=transfer["omega"].map(omega_label))
        wide = transfer.pivot(index="row", columns="column", values="cell")
        wide = wide.reindex(index=[omega_label(o) for o in omegas], columns=ordered_columns(transfer["column"]))
        baseline = cells[cells["column"] == "Baseline"]["cell"]
        if len(baseline):
            wide.loc["Baseline"] = baseline.iloc[0]
        wide.index.name = "omega"
    wide.columns.name = None
    return wide.fillna("")


SOURCE_COLUMNS = ["run", "tasks", "seed", "steps", "task", "first", "final", "best"]


def source_table(evals: pd.DataFrame, window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """How each source run did on each of its tasks: the return of its first evaluation (step 0), its
    final performance (the mean over the last `window` steps) and its best evaluation (SOURCE_COLUMNS)."""
    sources = evals[evals["kind"] == "source"]
    if sources.empty:
        return pd.DataFrame(columns=SOURCE_COLUMNS)
    first = per_run_metric(sources, "first", lambda curve: float(curve["return"].iloc[0]))
    best = per_run_metric(sources, "best", lambda curve: float(curve["return"].max()))
    final = final_performance(sources, window)
    table = first.merge(final[["run", "task", "final"]], on=["run", "task"]).merge(
        best[["run", "task", "best"]], on=["run", "task"]
    )
    table["run"] = table["run"].map(lambda run: Path(run).name)  # the folder's name: no machine path in a table
    return table[SOURCE_COLUMNS].sort_values(["run", "task"]).reset_index(drop=True)
