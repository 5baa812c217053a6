"""Tables, learning curves and transfer metrics from a study's run folders (torch-free).

Reads the run-folder contract of the training code (ftlkit.runfolder): DIR/params.yaml,
DIR/eval.csv (one row per evaluation episode, `step` in environment steps) and the
marker DIR/done of a complete run. Runs may be nested anywhere below a root folder.

Loading
    load_runs(root, complete_only=True)        one row per run (RUN_COLUMNS)
    load_evals(root, complete_only=True)       one row per (run, task, step); return averaged over episodes
Per-run metrics: one row per (run, task), with the run columns
    overall_performance(evals)                 mean of all evaluation returns (paper: "average episode return")
    final_performance(evals, window=100_000)   mean of the evaluations in the last `window` steps (boundaries)
    jumpstart(evals, first_k=1)                mean of the first k evaluations, and its excess over the baseline's
    area_under_curve(evals)                    trapezoid area over steps / step span (return units)
    time_to_threshold(evals, threshold)        first step with return >= threshold (NaN if never)
The paper's tables
    condition_summary(evals, metric, window)   per condition: across-seed mean, std, pooled std, n_seeds
    pooled_std(evals, metric, window)          the authors' std, pooled over seeds and time points
    paper_table_numeric(evals, omega, ...)     long table behind the omega = 0.2 / 0.0 tables
    paper_table(evals, omega, ...)             the same as 'mean ± std' strings, targets x sources
    omega_table_numeric(evals, target, ...)    long table behind an omega-sweep table
    omega_table(evals, target, ...)            the same as strings, omegas x sources plus a Baseline row
    format_table(numeric, rows, std, decimals) wide 'mean ± std' strings from a long table
    paper_reference(table=None)                the paper's own numbers (paper_results.csv)
    comparison_table(ours_numeric, table)      ours beside the paper's, with a note per row
Curves and interval estimates
    seed_curves(evals)                         per (condition, run, step): each seed's curve
    learning_curves(evals)                     per (condition, step): mean and std across seeds
    plot_learning_curves(evals, ...)           one panel per target, mean ± 1 std band and each seed
    plot_policy_evaluation(curves, final)      runs' eval curves beside their final and a random policy
    interval(samples, statistic, ...)          seeded percentile bootstrap (scipy.stats.bootstrap),
                                               stratified over several samples
    iqm(values), probability_of_improvement(x, y)
Transfer metrics (Taylor and Stone, 2009) and aggregates (Agarwal et al., 2021)
    per_run_metrics(evals, first_k, window)    per run: jumpstart, auc, auc_raw, final
    transfer_metrics_table(evals, ...)         per condition over seeds, with intervals: jumpstart, AUC,
                                               final, transfer ratio, probabilities of improvement,
                                               time to threshold, negative-transfer flags
    aggregate_metrics(evals, ...)              per condition across targets: IQM of the baseline-
                                               normalised final, probabilities of improvement
    performance_profile(evals, ...)            fraction of runs above each tau, with bands
    plot_performance_profile(profile)
The study report (notebooks/04_report.ipynb)
    report_tables(evals, omega, window, ...)   every table of the report by name, numeric
    scale_note(runs)                           the report's first line: profiles, budgets and seeds
    format_intervals(table, metrics)           'value [low, high]' strings for display
    plot_omega_sweep(numeric)                  a metric against omega, one line per source count
    style_table(table, decimals)               a table for display (rounded, blanks for NaN, no index)

A condition is the set of runs that differ only in their seed (CONDITION_COLUMNS: target,
task, kind, transfer plan, omega, omega_dynamics, source set, budget, profile). The paper's
tables use transfer plan 'paper'; the table functions take plan= for the others.
Two standard deviations are reported, and every table says which one it shows:
  std         sample std (ddof=1) across seeds of the per-run metric (this study's choice);
  pooled_std  np.std (ddof=0) of all evaluation returns entering the metric, pooled over
              seeds and time points, as the authors' plotting script computed it
              (plotting-multi-fractransf.py); the paper's tables show this one.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np
import pandas as pd
from scipy import stats

from ftlkit import paper
from ftlkit.errors import ConfigError
from ftlkit.runfolder import EVAL_COLUMNS, EVAL_FILE, PARAMS_FILE, is_complete, read_params
from ftlkit.paper import RESULTS as PAPER_RESULTS, SEEDS as PAPER_SEEDS, SOURCE_SETS as PAPER_SOURCE_SETS, \
    TABLES as PAPER_TABLES, TARGET_STEPS as PAPER_STEPS, TARGETS as PAPER_TARGETS  # noqa: F401 - the names of before

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TASK_TITLES = {
    "halfcheetah": "HalfCheetah",
    "hopper": "Hopper",
    "walker2d": "Walker2D",
    "invertedpendulum": "InvertedPendulum",
    "inverteddoublependulum": "InvertedDoublePendulum",
    "ant": "Ant",
}
IDP_NOTE = "our swing-up reward differs from the authors' unpublished one: scores are not comparable"

KINDS = ("source", "baseline", "transfer")
METRICS = ("overall", "final")
RUN_COLUMNS = [
    "run", "kind", "target", "tasks", "n_sources", "source_tasks",
    "omega", "omega_dynamics", "plan", "seed", "steps", "profile", "source", "eval_every",
]
CONDITION_COLUMNS = [
    "target", "task", "kind", "plan", "omega", "omega_dynamics", "n_sources", "source_tasks", "steps", "profile",
]
TABLE_COLUMNS = [
    "target", "kind", "plan", "omega", "omega_dynamics", "n_sources", "column", "metric",
    "mean", "std", "pooled_std", "n_seeds", "steps", "profile", "source_tasks",
]
_KIND_ORDER = {"transfer": 0, "baseline": 1, "source": 2}


# ---------------------------------------------------------------- loading


def _run_folders(root: Path, complete_only: bool) -> list[Path]:
    """Folders below root with params.yaml next to eval.csv (and a done marker if complete_only)."""
    if not root.is_dir():
        raise ConfigError(f"root {str(root)!r} is not a directory")
    folders = sorted(p.parent for p in root.rglob(PARAMS_FILE) if (p.parent / EVAL_FILE).is_file())
    return [f for f in folders if not complete_only or is_complete(f)]


def _run_row(folder: Path) -> dict:
    """One load_runs row from a run folder's params.yaml."""
    path = folder / PARAMS_FILE
    params = read_params(folder)
    for key in ("kind", "tasks", "seed", "steps"):
        if params.get(key) is None:
            raise ConfigError(f"{path}: missing {key!r}")
    kind, tasks = params["kind"], params["tasks"]
    if not isinstance(tasks, list) or not tasks:
        raise ConfigError(f"{path}: tasks must be a non-empty list, got {tasks!r}")
    if kind not in KINDS:
        raise ConfigError(f"{path}: kind must be one of {KINDS}, got {kind!r}")
    if kind != "source" and len(tasks) != 1:
        raise ConfigError(f"{path}: a {kind} run needs exactly one task, got {tasks}")
    sources = list(params.get("source_tasks") or [])
    omega, omega_dynamics = params.get("omega"), params.get("omega_dynamics")
    return {
        "run": str(folder),
        "kind": kind,
        "target": "+".join(tasks),
        "tasks": "+".join(tasks),
        "n_sources": len(sources),
        "source_tasks": "+".join(sources),
        "omega": math.nan if omega is None else float(omega),
        "omega_dynamics": math.nan if omega_dynamics is None else float(omega_dynamics),
        "plan": params.get("plan"),
        "seed": int(params["seed"]),
        "steps": int(params["steps"]),
        "profile": params.get("profile"),
        "source": params.get("source"),
        "eval_every": math.nan if params.get("eval_every") is None else int(params["eval_every"]),
    }


def load_runs(root: str | os.PathLike, complete_only: bool = True) -> pd.DataFrame:
    """One row per run below root; tasks and source_tasks are '+'-joined, omega is NaN when unset."""
    rows = [_run_row(f) for f in _run_folders(Path(root), complete_only)]
    return pd.DataFrame(rows, columns=RUN_COLUMNS)


def _read_evals(folder: Path) -> pd.DataFrame:
    """A run's eval.csv averaged over evaluation episodes: one row per (task, step)."""
    path = folder / EVAL_FILE
    episodes = pd.read_csv(path)
    missing = sorted(set(EVAL_COLUMNS) - set(episodes.columns))
    if missing:
        raise ConfigError(f"{path}: missing columns {missing}")
    per_step = episodes.groupby(["task", "step"], as_index=False).agg(
        **{"return": ("return", "mean"), "length": ("length", "mean"), "episodes": ("episode", "size")}
    )
    return per_step.assign(run=str(folder))


def load_evals(root: str | os.PathLike, complete_only: bool = True) -> pd.DataFrame:
    """Evaluations joined with the run columns: one row per (run, task, step), return averaged over episodes."""
    runs = load_runs(root, complete_only)
    columns = ["run", "task", "step", "return", "length", "episodes"]
    frames = [_read_evals(Path(run))[columns] for run in runs["run"]]
    evals = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=columns)
    return runs.merge(evals, on="run").sort_values(["run", "task", "step"]).reset_index(drop=True)


# ---------------------------------------------------------------- per-run metrics


def _check_evals(evals: pd.DataFrame) -> None:
    """Raise if evals lacks the columns that load_evals writes."""
    missing = sorted(set(RUN_COLUMNS + ["task", "step", "return"]) - set(evals.columns))
    if missing:
        raise ConfigError(f"evals is missing columns {missing}; build it with load_evals")


def _per_run(evals: pd.DataFrame, name: str, fn: Callable[[pd.DataFrame], float]) -> pd.DataFrame:
    """fn applied to each (run, task) curve sorted by step; one row per (run, task) with the run columns."""
    _check_evals(evals)
    values = {key: fn(curve.sort_values("step")) for key, curve in evals.groupby(["run", "task"], sort=False)}
    meta = evals.drop_duplicates(["run", "task"])[RUN_COLUMNS + ["task"]].reset_index(drop=True)
    return meta.assign(**{name: [values[key] for key in zip(meta["run"], meta["task"])]})


def _mean_return(curve: pd.DataFrame) -> float:
    """Mean evaluation return of a curve."""
    return float(curve["return"].mean())


def _final_rows(evals: pd.DataFrame, window: float) -> pd.DataFrame:
    """The evaluations in each run's final window: boundary > last boundary - window, where an evaluation's
    boundary is its step floored to its run's eval_every (as the curves count it), so that every seed's
    window holds the same number of evaluations."""
    if not window > 0:
        raise ConfigError(f"window must be > 0 environment steps, got {window}")
    boundary = pd.Series(_boundary_steps(evals), index=evals.index)
    last = boundary.groupby([evals["run"], evals["task"]]).transform("max")
    return evals[boundary > last - window]


def _metric_rows(evals: pd.DataFrame, metric: str, window: float) -> pd.DataFrame:
    """The evaluations that enter a table metric ('overall': all; 'final': the final window)."""
    if metric not in METRICS:
        raise ConfigError(f"metric must be one of {METRICS}, got {metric!r}")
    return evals if metric == "overall" else _final_rows(evals, window)


def overall_performance(evals: pd.DataFrame) -> pd.DataFrame:
    """Per run: mean of all its evaluation returns, column 'overall'."""
    return _per_run(evals, "overall", _mean_return)


def final_performance(evals: pd.DataFrame, window: float = 100_000) -> pd.DataFrame:
    """Per run: mean of the evaluations with step > last step - window, column 'final'."""
    return _per_run(_final_rows(evals, window), "final", _mean_return)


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
    per_run = _per_run(evals, "jumpstart_return", lambda curve: float(curve["return"].iloc[:first_k].mean()))
    return per_run.assign(jumpstart=per_run["jumpstart_return"] - _baseline_mean(per_run, "jumpstart_return"))


def _normalised_auc(curve: pd.DataFrame) -> float:
    """Trapezoid area under return-vs-step divided by the step span (a lone point: its return)."""
    steps, returns = curve["step"].to_numpy(float), curve["return"].to_numpy(float)
    span = steps[-1] - steps[0]
    return float(np.trapezoid(returns, steps) / span) if span > 0 else float(returns.mean())


def area_under_curve(evals: pd.DataFrame) -> pd.DataFrame:
    """Per run: normalised trapezoid area under the evaluation curve, column 'auc' (return units)."""
    return _per_run(evals, "auc", _normalised_auc)


def time_to_threshold(evals: pd.DataFrame, threshold: float) -> pd.DataFrame:
    """Per run: first step whose evaluation return is >= threshold, column 'time_to_threshold' (NaN if never)."""

    def first_hit(curve: pd.DataFrame) -> float:
        hits = curve["step"][curve["return"] >= threshold]
        return float(hits.iloc[0]) if len(hits) else math.nan

    return _per_run(evals, "time_to_threshold", first_hit)


# ---------------------------------------------------------------- labels and order


def _omega_label(omega: float) -> str:
    """0.0, 0.2, 0.25 as the paper writes them."""
    text = f"{omega:g}"
    return text if "." in text else text + ".0"


def condition_label(
    kind: str, omega: float, n_sources: int, plan: str | None = "paper", omega_dynamics: float = math.nan
) -> str:
    """'baseline', 'source' or e.g. 'transfer ω=0.2 (2 tasks)'; a plan other than 'paper' is named."""
    if kind != "transfer":
        return kind
    parts = ["transfer"] + ([plan] if isinstance(plan, str) and plan != "paper" else [])
    parts += [f"{name}={_omega_label(value)}" for name, value in (("ω", omega), ("ω_dyn", omega_dynamics))
              if not pd.isna(value)]
    return " ".join(parts) + f" ({n_sources} task{'' if n_sources == 1 else 's'})"


def _label(condition: dict) -> str:
    """condition_label of a mapping with the CONDITION_COLUMNS."""
    keys = ("kind", "omega", "n_sources", "plan", "omega_dynamics")
    return condition_label(*(condition[k] for k in keys))


def _column_label(kind: str, n_sources: int) -> str:
    """Table column of a condition: 'Baseline' or e.g. '2 Tasks'."""
    if kind == "baseline":
        return "Baseline"
    return f"{n_sources} Task{'' if n_sources == 1 else 's'}"


def _target_rank(target: str) -> int:
    """Position of a target in the paper's tables (unknown targets last)."""
    return paper.TARGETS.index(target) if target in paper.TARGETS else len(paper.TARGETS)


def _ordered_targets(targets: Iterable[str]) -> list[str]:
    """Distinct targets in the paper's order."""
    return sorted(set(targets), key=lambda t: (_target_rank(t), t))


def _ordered_columns(columns: Iterable[str]) -> list[str]:
    """Distinct table columns: '1 Task', '2 Tasks', ... then 'Baseline'."""
    return sorted(set(columns), key=lambda c: (c == "Baseline", 0 if c == "Baseline" else int(c.split()[0])))


def _sort_conditions(frame: pd.DataFrame, then: Sequence[str] = ()) -> pd.DataFrame:
    """Rows in the paper's order: target, then transfer (by omega and sources) before the baseline, then `then`."""
    if frame.empty:
        return frame.reset_index(drop=True)
    ranked = frame.assign(_t=frame["target"].map(_target_rank), _k=frame["kind"].map(_KIND_ORDER))
    by = ["_t", "target", "task", "_k", "plan", "omega", "omega_dynamics", "n_sources", "source_tasks", *then]
    return ranked.sort_values(by, na_position="last").drop(columns=["_t", "_k"]).reset_index(drop=True)


# ---------------------------------------------------------------- tables


def condition_summary(evals: pd.DataFrame, metric: str = "overall", window: float = 100_000) -> pd.DataFrame:
    """Per condition: across-seed mean and sample std (ddof=1) of the per-run metric, pooled std, n_seeds."""
    rows_in = _metric_rows(evals, metric, window)
    per_run = _per_run(rows_in, "value", _mean_return)
    out = []
    for key, group in per_run.groupby(CONDITION_COLUMNS, dropna=False, sort=False):
        condition = dict(zip(CONDITION_COLUMNS, key))
        repeated = sorted(set(group["seed"][group["seed"].duplicated()]))
        if repeated:
            raise ConfigError(f"evals holds several runs with seed(s) {repeated} for {condition}; filter it first")
        pooled = rows_in[rows_in["run"].isin(group["run"]) & (rows_in["task"] == condition["task"])]["return"]
        out.append({
            **condition,
            "label": _label(condition),
            "metric": metric,
            "mean": group["value"].mean(),
            "std": group["value"].std(ddof=1),
            "pooled_std": float(np.std(pooled.to_numpy(float))),  # ddof=0, as np.std in the authors' script
            "n_seeds": len(group),
        })
    return _sort_conditions(pd.DataFrame(out))


def pooled_std(evals: pd.DataFrame, metric: str = "overall", window: float = 100_000) -> pd.DataFrame:
    """Per condition: the authors' std, np.std (ddof=0) of all evaluation returns of its seeds and time points."""
    return condition_summary(evals, metric, window)[CONDITION_COLUMNS + ["pooled_std"]]


def _table_cells(summary: pd.DataFrame, unique: list[str]) -> pd.DataFrame:
    """Baseline and transfer conditions as table cells, refusing two conditions in one cell."""
    cells = summary[summary["kind"].isin(["baseline", "transfer"])]
    cells = cells.assign(column=[_column_label(k, n) for k, n in zip(cells["kind"], cells["n_sources"])])
    clashes = cells[cells.duplicated(unique, keep=False)]
    if len(clashes):
        cells_text = sorted(set(map(str, clashes[unique].itertuples(index=False, name=None))))
        raise ConfigError(
            f"several conditions fall in table cell(s) {cells_text} (they differ in source_tasks, "
            "omega_dynamics, steps or profile); filter evals first"
        )
    return cells[TABLE_COLUMNS].reset_index(drop=True)


def paper_table_numeric(
    evals: pd.DataFrame, omega: float, metric: str = "overall", window: float = 100_000, plan: str = "paper"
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
    evals: pd.DataFrame, target: str, metric: str = "overall", window: float = 100_000, plan: str = "paper"
) -> pd.DataFrame:
    """Long table behind an omega-sweep table: one row per (omega, column) of a target's plan, baseline omega NaN."""
    if target not in set(evals["target"]):
        raise ConfigError(f"target {target!r} has no runs in evals")
    summary = condition_summary(evals[evals["target"] == target], metric, window)
    keep = (summary["kind"] == "baseline") | ((summary["kind"] == "transfer") & (summary["plan"] == plan))
    return _table_cells(summary[keep], ["omega", "column"])


def format_cell(mean: float, std: float, decimals: int = 0) -> str:
    """'mean ± std' rounded like the paper; just the mean if std is undefined (one seed), '' if no mean."""
    if pd.isna(mean):
        return ""
    if pd.isna(std):
        return f"{mean:.{decimals}f}"
    return f"{mean:.{decimals}f} ± {std:.{decimals}f}"


def format_table(
    numeric: pd.DataFrame, rows: str = "target", std: str = "std", decimals: int = 0
) -> pd.DataFrame:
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
        wide = wide.reindex(index=_ordered_targets(cells["target"]), columns=_ordered_columns(cells["column"]))
    else:
        if cells["target"].nunique() > 1:
            raise ConfigError("rows='omega' needs a table of one target; filter numeric by target")
        transfer = cells[cells["column"] != "Baseline"]
        omegas = sorted(set(transfer["omega"]))
        transfer = transfer.assign(row=transfer["omega"].map(_omega_label))
        wide = transfer.pivot(index="row", columns="column", values="cell")
        wide = wide.reindex(index=[_omega_label(o) for o in omegas], columns=_ordered_columns(transfer["column"]))
        baseline = cells[cells["column"] == "Baseline"]["cell"]
        if len(baseline):
            wide.loc["Baseline"] = baseline.iloc[0]
        wide.index.name = "omega"
    wide.columns.name = None
    return wide.fillna("")


def paper_table(
    evals: pd.DataFrame,
    omega: float,
    metric: str = "overall",
    window: float = 100_000,
    std: str = "std",
    decimals: int = 0,
    plan: str = "paper",
) -> pd.DataFrame:
    """The paper's omega table from our runs: targets x sources, 'mean ± std' across seeds (std: see format_table)."""
    return format_table(paper_table_numeric(evals, omega, metric, window, plan), "target", std, decimals)


def omega_table(
    evals: pd.DataFrame,
    target: str,
    metric: str = "overall",
    window: float = 100_000,
    std: str = "std",
    decimals: int = 0,
    plan: str = "paper",
) -> pd.DataFrame:
    """The paper's omega-sweep table of one target: omegas x sources plus a Baseline row, 'mean ± std'."""
    return format_table(omega_table_numeric(evals, target, metric, window, plan), "omega", std, decimals)


def paper_reference(table: str | None = None) -> pd.DataFrame:
    """The paper's numbers (all tables, or one of paper.TABLES): mean ± its pooled std, with a 'column' label
    and 'std_doubt', why that std is doubtful (blank if it is not)."""
    if table is not None and table not in paper.TABLES:
        raise ConfigError(f"table must be one of {paper.TABLES}, got {table!r}")
    ref = pd.read_csv(paper.RESULTS, dtype={"sources": str, "mean": float, "std": float})
    ref = ref.assign(std_doubt=_paper_std_doubts(ref))
    if table is not None:
        ref = ref[ref["table"] == table]
    labels = ["Baseline" if s == "baseline" else f"{s} Tasks" for s in ref["sources"]]
    return ref.assign(column=labels).reset_index(drop=True)


def _paper_std_doubts(ref: pd.DataFrame) -> list[str]:
    """A final-table std that repeats the overall table's std of the same cell (omega, target, sources) is
    doubtful: the two tables average different evaluations (7 of the 12 two-task cells do)."""
    overall = {(t.removeprefix("overall_"), target, sources): std
               for t, target, sources, std in ref[["table", "target", "sources", "std"]].itertuples(index=False)
               if t.startswith("overall_")}
    doubts = []
    for _, row in ref.iterrows():
        twin = overall.get((row["table"].removeprefix("final_"), row["target"], row["sources"]))
        repeats = row["table"].startswith("final_") and twin == row["std"]
        doubts.append("repeats the overall table's std" if repeats else "")
    return doubts


def _comparison_note(row: pd.Series) -> str:
    """Why a row of ours and the paper's may not compare."""
    notes = [IDP_NOTE] if row["target"] == "inverteddoublependulum" else []
    if pd.isna(row["ours_mean"]):
        return "; ".join(notes + ["no runs of ours"])
    if pd.isna(row["paper_mean"]):
        notes.append("not in the paper")
    if row["steps"] != paper.TARGET_STEPS:
        notes.append(f"budgets differ: ours {int(row['steps']):,} env steps, the paper's {paper.TARGET_STEPS:,}")
    if isinstance(row.get("paper_std_doubt"), str) and row["paper_std_doubt"]:
        notes.append(f"the paper's std is doubtful: {row['paper_std_doubt']}")
    if row["n_seeds"] != paper.SEEDS:
        notes.append(f"ours {int(row['n_seeds'])} seeds, the paper's {paper.SEEDS}")
    paper_sources = paper.SOURCE_SETS.get(row["target"], ())[: int(row["n_sources"])]
    if row["column"] != "Baseline" and set(row["source_tasks"].split("+")) != set(paper_sources):
        notes.append(f"source tasks differ: ours {row['source_tasks']}, the paper's {'+'.join(paper_sources)}")
    return "; ".join(notes)


def comparison_table(ours_numeric: pd.DataFrame, table: str) -> pd.DataFrame:
    """Ours (paper_table_numeric / omega_table_numeric) beside one of the paper's tables, with a 'note' per row.

    ours_std is across seeds (ddof=1), ours_pooled_std and paper_std are pooled over
    seeds and time points (the authors' way).
    """
    ref = paper_reference(table)
    metric = ref["metric"].iloc[0]
    if set(ours_numeric["metric"]) - {metric}:
        raise ConfigError(f"ours_numeric holds metric {sorted(set(ours_numeric['metric']))}, table {table!r} is {metric!r}")
    key = ["target", "column", "_omega"]
    ref = ref.assign(_omega=ref["omega"].round(6).fillna(-1.0))
    ours = ours_numeric.assign(_omega=ours_numeric["omega"].astype(float).round(6).fillna(-1.0))
    extra = sorted(set(ours["_omega"]) - set(ref["_omega"]))
    if extra:
        raise ConfigError(f"ours_numeric has omega {extra}, which table {table!r} does not report")
    ours = ours[key + ["mean", "std", "pooled_std", "n_seeds", "steps", "n_sources", "source_tasks"]].rename(
        columns={"mean": "ours_mean", "std": "ours_std", "pooled_std": "ours_pooled_std"}
    )
    theirs = ref[key + ["mean", "std", "std_doubt"]].rename(
        columns={"mean": "paper_mean", "std": "paper_std", "std_doubt": "paper_std_doubt"})
    merged = theirs.merge(ours, on=key, how="outer")
    merged = merged.assign(omega=merged["_omega"].where(merged["_omega"] >= 0))
    merged = merged.assign(note=merged.apply(_comparison_note, axis=1))
    merged = merged.assign(_t=merged["target"].map(_target_rank), _b=merged["column"] == "Baseline")
    merged = merged.sort_values(["_t", "target", "_b", "_omega", "column"]).reset_index(drop=True)
    return merged[[
        "target", "omega", "column", "ours_mean", "ours_std", "ours_pooled_std", "n_seeds", "steps",
        "paper_mean", "paper_std", "paper_std_doubt", "note",
    ]]


# ---------------------------------------------------------------- curves


def _boundary_steps(evals: pd.DataFrame) -> np.ndarray:
    """Each evaluation's step floored to a multiple of its run's eval_every (the step itself if unknown)."""
    steps = evals["step"].to_numpy(float)
    every = evals["eval_every"].to_numpy(float)
    known = ~np.isnan(every)
    steps[known] = np.floor(steps[known] / every[known]) * every[known]
    return steps.astype(int)


def seed_curves(evals: pd.DataFrame) -> pd.DataFrame:
    """Per (condition, run, step): the run's mean evaluation return, each evaluation at its eval_every boundary."""
    _check_evals(evals)
    aligned = evals.assign(step=_boundary_steps(evals))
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
    curves.insert(1, "group", [_label(c) for c in curves[CONDITION_COLUMNS].to_dict("records")])
    return _sort_conditions(curves, then=["step"])


def _same(column: pd.Series, value) -> np.ndarray:
    """column == value, with NaN equal to NaN."""
    return column.isna().to_numpy() if pd.isna(value) else (column == value).to_numpy()


def _curve_style(kind: str, omega: float, n_sources: int, omegas: Sequence[float]) -> tuple[str, str]:
    """(colour, linestyle): baseline green, omega=0 orange, other omegas blue first; style by source count."""
    linestyle = {1: "-.", 2: "-", 3: "--", 4: ":"}.get(n_sources, "-")
    if kind == "baseline":
        return "tab:green", "-"
    if omega == 0:
        return "tab:orange", linestyle
    palette = ("tab:blue", "tab:purple", "tab:red", "tab:brown", "tab:pink", "tab:cyan")
    others = [o for o in omegas if o != 0]
    return palette[others.index(omega) % len(palette)], linestyle


def plot_learning_curves(
    evals: pd.DataFrame,
    targets: Sequence[str] | None = None,
    omegas: Sequence[float] | None = None,
    n_sources: Sequence[int] | None = None,
    ncols: int = 3,
    per_seed: bool = True,
) -> Figure:
    """Figure with one panel per target: each condition's mean over seeds with a ±1 std band, vs environment steps,
    and (per_seed) each seed's own curve as a thin line of the same style.

    omegas / n_sources select the transfer conditions (default all); the
    from-scratch baseline is always drawn. Returns a matplotlib Figure.
    """
    import matplotlib.pyplot as plt  # imported here so the tables never need a plotting backend

    if ncols < 1:
        raise ConfigError(f"ncols must be >= 1, got {ncols}")
    evals = evals[evals["kind"].isin(["baseline", "transfer"])]
    curves, seeds = learning_curves(evals), seed_curves(evals)
    transfer = curves["kind"] == "transfer"
    if omegas is not None:
        picked = np.isclose(curves["omega"].to_numpy(float)[:, None], np.asarray(omegas, float)[None, :]).any(axis=1)
        curves = curves[~transfer | picked]
        transfer = curves["kind"] == "transfer"
    if n_sources is not None:
        curves = curves[~transfer | curves["n_sources"].isin(n_sources)]
    available = _ordered_targets(curves["target"])
    targets = available if targets is None else list(targets)
    if not targets:
        raise ConfigError("evals holds no baseline or transfer runs to plot")
    unknown = sorted(set(targets) - set(available))
    if unknown:
        raise ConfigError(f"targets {unknown} have no runs to plot")
    all_omegas = sorted(set(curves["omega"].dropna()))
    ncols = min(ncols, len(targets))
    nrows = math.ceil(len(targets) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(5.5 * ncols, 3.8 * nrows), squeeze=False)
    for ax, target in zip(axes.flat, targets):
        for key, curve in curves[curves["target"] == target].groupby(CONDITION_COLUMNS, dropna=False, sort=False):
            condition = dict(zip(CONDITION_COLUMNS, key))
            color, linestyle = _curve_style(condition["kind"], condition["omega"], condition["n_sources"], all_omegas)
            low, high = curve["mean"] - curve["std"], curve["mean"] + curve["std"]
            ax.plot(curve["step"], curve["mean"], color=color, linestyle=linestyle, label=curve["group"].iloc[0])
            ax.fill_between(curve["step"], low, high, color=color, alpha=0.2, linewidth=0)
            if per_seed:
                runs = seeds[np.logical_and.reduce([_same(seeds[c], condition[c]) for c in CONDITION_COLUMNS])]
                for _, run in runs.groupby("run", sort=True):
                    ax.plot(run["step"], run["return"], color=color, linestyle=linestyle, linewidth=0.6, alpha=0.5)
        ax.set_title(TASK_TITLES.get(target, target))
        ax.set_xlabel("environment steps")
        ax.set_ylabel("episode return")
        ax.legend(fontsize="small")
    for ax in axes.flat[len(targets):]:
        fig.delaxes(ax)
    fig.tight_layout()
    return fig


def plot_policy_evaluation(curves: pd.DataFrame, final: pd.DataFrame) -> Figure:
    """Figure with one panel per task: each run's evaluation curve, its final policy and a random policy.

    curves: eval.csv rows with a `run` column (run, task, step, return); final: the rows of
    ftlkit.experiment.evaluate_run with a `run` column (run, task, policy, episode, return).
    The final policy is drawn as mean ± 1 std right of the curve's end, the random policy as a
    mean ± 1 std band.
    """
    import matplotlib.pyplot as plt

    missing = {"run", "task", "step", "return"} - set(curves.columns) | (
        {"run", "task", "policy", "return"} - set(final.columns))
    if missing:
        raise ConfigError(f"curves and final need the columns {sorted(missing)}")
    tasks = _ordered_targets(final["task"])
    if not tasks:
        raise ConfigError("final holds no evaluation rows to plot")
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes.flat, tasks):
        runs = final.loc[final["task"] == task, "run"].unique()
        end = curves.loc[curves["task"] == task, "step"].max()
        for k, run in enumerate(runs):
            curve = curves[(curves["run"] == run) & (curves["task"] == task)].groupby("step")["return"].mean()
            ours = final[(final["run"] == run) & (final["task"] == task) & (final["policy"] == "dreamer")]["return"]
            color = f"C{k}"
            ax.plot(curve.index, curve.to_numpy(), "o-", color=color, markersize=3, label=f"{run} (evaluations)")
            ax.errorbar([end * (1.03 + 0.03 * k)], [ours.mean()], [ours.std()], fmt="s", color=color, capsize=3,
                        label=f"final policy ({len(ours)} episodes, ±1 std)" if k == 0 else None)
        rand = final[(final["task"] == task) & (final["policy"] == "random")]["return"]
        ax.axhline(rand.mean(), color="red", label=f"random policy ({rand.mean():.0f} ± {rand.std():.0f})")
        ax.axhspan(rand.mean() - rand.std(), rand.mean() + rand.std(), color="red", alpha=0.2, linewidth=0)
        ax.set_title(TASK_TITLES.get(task, task))
        ax.set_xlabel("environment steps")
        ax.set_ylabel("episode return")
        ax.legend(fontsize="x-small")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- interval estimates (scipy.stats.bootstrap)
#
# rliable (Agarwal et al., 2021) is the reference for these estimates, but it does not install
# cleanly here: it requires arch < 8, and arch 7 fails to import with pandas 3. scipy.stats.bootstrap
# does the same job: given several samples it resamples each on its own, which is rliable's
# stratified bootstrap (runs resampled within each task, or within each condition).

CI = 0.95  # confidence level of every interval


def iqm(values: Sequence[float] | np.ndarray, axis: int | None = None):
    """Interquartile mean: the mean of the middle 50% (scipy.stats.trim_mean(values, 0.25))."""
    return stats.trim_mean(np.asarray(values, dtype=float), 0.25, axis=axis)


def _mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(values, axis=axis)


STATISTICS = {"mean": _mean, "iqm": iqm}  # across-seed statistics of transfer_metrics_table, by name


def interval(samples: Sequence[Sequence[float]], statistic: Callable, n_boot: int = 10_000, seed: int = 0,
             ci: float = CI) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap interval of statistic(*samples, axis=-1), each sample resampled on its own (stratified).

    Seeded: the same samples give the same interval. A sample of fewer than two values has
    no interval (NaN). statistic may return several values (then low and high are arrays).
    """
    if n_boot < 1:
        raise ConfigError(f"n_boot must be >= 1, got {n_boot}")
    if not 0 < ci < 1:
        raise ConfigError(f"ci must be in (0, 1), got {ci}")
    samples = tuple(np.asarray(s, dtype=float) for s in samples)
    if not samples or any(s.ndim != 1 for s in samples):
        raise ConfigError("samples must be one or more 1-D sequences")
    if min(s.size for s in samples) < 2:
        shape = np.shape(statistic(*samples, axis=-1))
        return np.full(shape, np.nan), np.full(shape, np.nan)
    result = stats.bootstrap(samples, statistic, n_resamples=n_boot, confidence_level=ci, method="percentile",
                             vectorized=True, rng=np.random.default_rng(seed))
    return result.confidence_interval.low, result.confidence_interval.high


def probability_of_improvement(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of a run of X and a run of Y (rliable's definition)."""
    x, y = np.moveaxis(x, axis, -1)[..., :, None], np.moveaxis(y, axis, -1)[..., None, :]  # [..., n, 1], [..., 1, m]
    return ((x > y) + 0.5 * (x == y)).mean(axis=(-2, -1))


def _mean_poi(*pairs: np.ndarray, axis: int = -1) -> np.ndarray:
    """The mean over tasks of probability_of_improvement; pairs = x_1, y_1, x_2, y_2, ..."""
    return np.mean([probability_of_improvement(x, y, axis) for x, y in zip(pairs[::2], pairs[1::2])], axis=0)


def _ratio_of_means(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) / np.mean(y, axis=axis)


def _pooled_iqm(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
    """IQM of all runs of all tasks together."""
    return iqm(np.concatenate([np.moveaxis(s, axis, -1) for s in samples], axis=-1), axis=-1)


def _fraction_above(taus: np.ndarray):
    """statistic(*samples): per tau, the fraction of all runs with a score above it -> [len(taus), ...]."""
    def statistic(*samples: np.ndarray, axis: int = -1) -> np.ndarray:
        scores = np.concatenate([np.moveaxis(s, axis, -1) for s in samples], axis=-1)  # [..., runs]
        return np.stack([(scores > tau).mean(axis=-1) for tau in taus])
    return statistic


# ---------------------------------------------------------------- transfer metrics (Taylor and Stone, 2009)


GROUP_COLUMNS = ["kind", "plan", "omega", "omega_dynamics", "n_sources", "steps", "profile"]  # a condition, any target
_MATCH_COLUMNS = ["target", "task", "plan", "omega_dynamics", "n_sources", "source_tasks", "steps", "profile"]


def per_run_metrics(evals: pd.DataFrame, first_k: int = 1, window: float = 100_000) -> pd.DataFrame:
    """Per baseline and transfer run: jumpstart (and jumpstart_return), auc (normalised), auc_raw, final."""
    runs = evals[evals["kind"].isin(["baseline", "transfer"])]
    keys = ["run", "task"]
    per_run = jumpstart(runs, first_k)
    per_run = per_run.merge(area_under_curve(runs)[keys + ["auc"]], on=keys)
    raw = _per_run(runs, "auc_raw", lambda c: float(np.trapezoid(c["return"], c["step"])))
    per_run = per_run.merge(raw[keys + ["auc_raw"]], on=keys)
    return per_run.merge(final_performance(runs, window)[keys + ["final"]], on=keys)


def _conditions(per_run: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """(condition, its runs) for every condition of per_run, in the paper's order."""
    groups = [(dict(zip(CONDITION_COLUMNS, key)), group)
              for key, group in per_run.groupby(CONDITION_COLUMNS, dropna=False, sort=False)]
    order = _sort_conditions(pd.DataFrame([c for c, _ in groups]).assign(_i=range(len(groups))))["_i"]
    return [groups[i] for i in order]


def _matching(per_run: pd.DataFrame, condition: dict, kind: str, omega: float | None = None) -> pd.DataFrame:
    """The runs of the baseline (kind 'baseline') or of the transfer at omega that match a condition's target,
    budget and profile (and, for a transfer, its plan, source tasks and omega_dynamics)."""
    columns = ["task", "steps", "profile"] if kind == "baseline" else _MATCH_COLUMNS
    mask = (per_run["kind"] == kind).to_numpy().copy()
    for column in columns:
        mask &= _same(per_run[column], condition[column])
    if omega is not None:
        mask &= np.isclose(per_run["omega"].to_numpy(float), omega)
    return per_run[mask]


def _first_steps(evals: pd.DataFrame, thresholds: dict[str, float]) -> dict[tuple[str, str], float]:
    """Per (run, task): time_to_threshold at its task's threshold (NaN if never, or if the task has none)."""
    per_task = [time_to_threshold(rows, thresholds[task]) for task, rows in evals.groupby("task") if task in thresholds]
    firsts = pd.concat(per_task) if per_task else pd.DataFrame(columns=["run", "task", "time_to_threshold"])
    return dict(zip(zip(firsts["run"], firsts["task"]), firsts["time_to_threshold"]))


def transfer_metrics_table(
    evals: pd.DataFrame,
    first_k: int = 1,
    window: float = 100_000,
    thresholds: dict[str, float] | None = None,
    n_boot: int = 10_000,
    seed: int = 0,
    statistic: str = "mean",
) -> pd.DataFrame:
    """Per baseline and transfer condition, over its seeds, with 95% percentile bootstrap intervals (<m>_low, <m>_high):

    jumpstart, auc, final   `statistic` (mean or iqm) of the per-run metric (per_run_metrics)
    transfer_ratio          the transfer's mean raw area under the curve over the baseline's
    poi_baseline            probability that a transfer run's final beats a baseline run's
    poi_omega0              the same against the omega = 0 runs of the same source set and plan
    threshold               the task's return threshold: `thresholds[task]`, by default the baseline's mean final
    time_to_threshold       mean first step reaching it over the seeds that do; never_reached: the seeds that do not
    negative_transfer       the metrics whose interval lies wholly below the baseline ('' if none)
    """
    if statistic not in STATISTICS:
        raise ConfigError(f"statistic must be one of {tuple(STATISTICS)}, got {statistic!r}")
    stat = STATISTICS[statistic]
    per_run = per_run_metrics(evals, first_k, window)
    base_final = per_run[per_run["kind"] == "baseline"].groupby("task")["final"].mean().to_dict()
    thresholds = {**base_final, **(thresholds or {})}
    first = _first_steps(evals[evals["run"].isin(per_run["run"])], thresholds)
    per_run = per_run.assign(first_step=[first.get(key, math.nan) for key in zip(per_run["run"], per_run["task"])])
    rows = []
    for condition, group in _conditions(per_run):
        row = {**condition, "label": _label(condition), "n_seeds": len(group)}
        for metric in ("jumpstart", "auc", "final"):
            values = group[metric].to_numpy(float)
            row[metric] = float(stat(values))
            row[f"{metric}_low"], row[f"{metric}_high"] = map(float, interval([values], stat, n_boot, seed))
        baseline = _matching(per_run, condition, "baseline")
        omega0 = _matching(per_run, condition, "transfer", 0.0)
        comparisons = {
            "transfer_ratio": (_ratio_of_means, "auc_raw", baseline),
            "poi_baseline": (probability_of_improvement, "final", baseline),
            "poi_omega0": (probability_of_improvement, "final", omega0),
        }
        for name, (fn, metric, other) in comparisons.items():
            own = condition["kind"] == "baseline" or (name == "poi_omega0" and condition["omega"] == 0)
            samples = [group[metric].to_numpy(float), other[metric].to_numpy(float)]
            if own or not len(other):
                row[name] = row[f"{name}_low"] = row[f"{name}_high"] = math.nan
                continue
            row[name] = float(fn(*samples))
            row[f"{name}_low"], row[f"{name}_high"] = map(float, interval(samples, fn, n_boot, seed))
        steps = group["first_step"]
        row["threshold"] = thresholds.get(condition["task"], math.nan)
        row["time_to_threshold"] = float(steps.mean())
        row["never_reached"] = int(steps.isna().sum())
        row["negative_transfer"] = _negative_transfer(row, baseline, stat) if condition["kind"] == "transfer" else ""
        rows.append(row)
    return pd.DataFrame(rows)


def _negative_transfer(row: dict, baseline: pd.DataFrame, stat: Callable) -> str:
    """The metrics of a transfer condition whose interval lies wholly below the baseline's value."""
    if not len(baseline):
        return ""
    below = {
        "jumpstart": row["jumpstart_high"] < 0,
        "auc": row["auc_high"] < stat(baseline["auc"].to_numpy(float)),
        "final": row["final_high"] < stat(baseline["final"].to_numpy(float)),
        "transfer_ratio": row["transfer_ratio_high"] < 1,
        "poi_baseline": row["poi_baseline_high"] < 0.5,
    }
    return ", ".join(name for name, flag in below.items() if flag)


def normalised_final(per_run: pd.DataFrame) -> pd.DataFrame:
    """per_run with 'score' = final / the baseline's mean final on its task (1: the baseline's level).

    A task whose baseline mean final is not positive cannot be normalised so: its runs get NaN.
    """
    base = per_run[per_run["kind"] == "baseline"].groupby(["task", "steps", "profile"], dropna=False)["final"].mean()
    scale = base.where(base > 0).rename("_scale").reset_index()
    merged = per_run.merge(scale, on=["task", "steps", "profile"], how="left")
    return merged.assign(score=merged["final"] / merged["_scale"]).drop(columns="_scale")


def _groups(per_run: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """(condition across targets, its runs), baseline last."""
    groups = [(dict(zip(GROUP_COLUMNS, key)), group)
              for key, group in per_run.groupby(GROUP_COLUMNS, dropna=False, sort=False)]
    return sorted(groups, key=lambda g: (_KIND_ORDER[g[0]["kind"]], str(g[0]["plan"]), g[0]["omega"],
                                         g[0]["n_sources"], g[0]["steps"], str(g[0]["profile"])))


def _task_samples(group: pd.DataFrame, column: str) -> list[np.ndarray]:
    """One sample of `column` per task (tasks sorted), NaN dropped."""
    return [g[column].dropna().to_numpy(float) for _, g in sorted(group.groupby("task")) if g[column].notna().any()]


def aggregate_metrics(evals: pd.DataFrame, window: float = 100_000, n_boot: int = 10_000,
                      seed: int = 0) -> pd.DataFrame:
    """Per condition across its targets (rliable's aggregates, stratified bootstrap over each target's runs):

    iqm_score       IQM of the baseline-normalised final return (normalised_final) of all its runs
    poi_baseline    probability of improvement over the baseline, averaged over targets
    poi_omega0      the same against omega = 0 of the same source set and plan
    targets         the targets it covers; score_targets those with a normalisable baseline
    """
    per_run = normalised_final(per_run_metrics(evals, window=window))
    rows = []
    for condition, group in _groups(per_run):
        row = {**condition, "label": _label(condition), "n_runs": len(group),
               "targets": "+".join(_ordered_targets(group["target"]))}
        scores = _task_samples(group, "score")
        row["score_targets"] = "+".join(_ordered_targets(group.loc[group["score"].notna(), "target"]))
        row["iqm_score"] = float(_pooled_iqm(*scores)) if scores else math.nan
        row["iqm_score_low"], row["iqm_score_high"] = (
            map(float, interval(scores, _pooled_iqm, n_boot, seed)) if scores else (math.nan, math.nan))
        for name, omega in (("poi_baseline", None), ("poi_omega0", 0.0)):
            pairs = []
            if condition["kind"] == "transfer" and not (omega == 0 and condition["omega"] == 0):
                for (_, task_runs) in sorted(group.groupby(_MATCH_COLUMNS, dropna=False), key=lambda g: str(g[0])):
                    reference = dict(zip(_MATCH_COLUMNS, task_runs[_MATCH_COLUMNS].iloc[0]))
                    other = _matching(per_run, reference, "baseline" if omega is None else "transfer", omega)
                    if len(other):
                        pairs += [task_runs["final"].to_numpy(float), other["final"].to_numpy(float)]
            row[name] = float(_mean_poi(*pairs)) if pairs else math.nan
            row[f"{name}_low"], row[f"{name}_high"] = (
                map(float, interval(pairs, _mean_poi, n_boot, seed)) if pairs else (math.nan, math.nan))
        rows.append(row)
    return pd.DataFrame(rows)


def performance_profile(evals: pd.DataFrame, window: float = 100_000, taus: Sequence[float] | None = None,
                        n_boot: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """Per condition across targets and per tau: the fraction of runs whose baseline-normalised final return
    exceeds tau (a performance profile, Agarwal et al. 2021), with its stratified bootstrap interval."""
    per_run = normalised_final(per_run_metrics(evals, window=window))
    scores = per_run["score"].dropna()
    if taus is None:
        taus = np.linspace(min(0.0, scores.min()), max(2.0, scores.max()), 41) if len(scores) else np.array([])
    taus = np.asarray(taus, dtype=float)
    rows = []
    for condition, group in _groups(per_run):
        samples = _task_samples(group, "score")
        if not samples or not len(taus):
            continue
        statistic = _fraction_above(taus)
        low, high = interval(samples, statistic, n_boot, seed)
        label = _label(condition)
        rows += [{**condition, "label": label, "tau": tau, "fraction": frac, "fraction_low": lo, "fraction_high": hi}
                 for tau, frac, lo, hi in zip(taus, statistic(*samples), low, high)]
    return pd.DataFrame(rows, columns=GROUP_COLUMNS + ["label", "tau", "fraction", "fraction_low", "fraction_high"])


def plot_performance_profile(profile: pd.DataFrame) -> Figure:
    """performance_profile as curves with their interval bands, one line per condition."""
    import matplotlib.pyplot as plt

    if profile.empty:
        raise ConfigError("profile holds no rows (no runs with a normalisable baseline)")
    fig, ax = plt.subplots(figsize=(6, 3.6))
    omegas = sorted(set(profile["omega"].dropna()))
    for label, curve in profile.groupby("label", sort=False):
        first = curve.iloc[0]
        color, linestyle = _curve_style(first["kind"], first["omega"], first["n_sources"], omegas)
        ax.plot(curve["tau"], curve["fraction"], color=color, linestyle=linestyle, label=label)
        ax.fill_between(curve["tau"], curve["fraction_low"], curve["fraction_high"], color=color, alpha=0.2,
                        linewidth=0)
    ax.set_xlabel("final return / the baseline's mean final return (τ)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------- the study report


def _has_transfer(numeric: pd.DataFrame) -> bool:
    return bool((numeric["kind"] == "transfer").any())


def report_tables(
    evals: pd.DataFrame, omega: float = 0.2, window: float = 100_000, statistic: str = "mean", n_boot: int = 10_000,
    seed: int = 0,
) -> dict[str, pd.DataFrame]:
    """Every table of the study report, numeric, by name (the report writes each to tables/<name>.csv).

    <metric>_omega<w>    paper_table_numeric for w = omega and 0.0, metric overall and final
    sweep_<target>_<metric>   omega_table_numeric of each target with transfer runs
    transfer_metrics     transfer_metrics_table: jumpstart, AUC, final (`statistic` over seeds), transfer
                         ratio, probabilities of improvement, time to threshold, negative transfer
    aggregate_metrics    aggregate_metrics: IQM and probabilities of improvement across targets
    performance_profile  performance_profile of the baseline-normalised final return
    paper_<table>        comparison_table with each of the paper's tables that covers our runs,
                         restricted to our targets (and, for the sweeps, the paper's omegas)
    A table without transfer runs of ours is left out. Every interval is seeded (seed): the
    same runs give the same tables.
    """
    if statistic not in STATISTICS:
        raise ConfigError(f"statistic must be one of {tuple(STATISTICS)}, got {statistic!r}")
    tables: dict[str, pd.DataFrame] = {}
    for w in dict.fromkeys((omega, 0.0)):
        for metric in METRICS:
            tables[f"{metric}_omega{_omega_label(w)}"] = paper_table_numeric(evals, w, metric, window)
    targets = _ordered_targets(evals.loc[evals["kind"] == "transfer", "target"])
    for target in targets:
        for metric in METRICS:
            tables[f"sweep_{target}_{metric}"] = omega_table_numeric(evals, target, metric, window)
    tables = {name: table for name, table in tables.items() if _has_transfer(table)}
    if targets:
        tables["transfer_metrics"] = transfer_metrics_table(
            evals, window=window, n_boot=n_boot, seed=seed, statistic=statistic)
        tables["aggregate_metrics"] = aggregate_metrics(evals, window, n_boot, seed)
        tables["performance_profile"] = performance_profile(evals, window, n_boot=n_boot, seed=seed)
    for name in paper.TABLES:
        ref = paper_reference(name)
        ours = tables.get(name) if not name.startswith("sweep_") else tables.get(f"{name}_overall")
        if ours is None:
            continue
        ours = ours[ours["omega"].isna() | ours["omega"].round(6).isin(ref["omega"].dropna().round(6))]
        compared = comparison_table(ours, name)
        tables[f"paper_{name}"] = compared[compared["target"].isin(ours["target"])].reset_index(drop=True)
    return tables


def scale_note(runs: pd.DataFrame) -> str:
    """One line for the top of a report: the profiles, budgets and seeds of its runs, beside the paper's."""
    if runs.empty:
        raise ConfigError("runs holds no runs (load_runs found no complete run folder)")
    targets = runs[runs["kind"] != "source"]
    sources = runs[runs["kind"] == "source"]
    profiles = ", ".join(sorted(map(str, set(runs["profile"]))))
    budgets = ", ".join(f"{b:,}" for b in sorted(set(targets["steps"]))) or "none"
    seeds = sorted(set(targets["seed"]))
    note = (f"Profile {profiles}: target runs of {budgets} environment steps (the paper: {paper.TARGET_STEPS:,}), "
            f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''} ({', '.join(map(str, seeds))}; the paper: "
            f"{paper.SEEDS})")
    if len(sources):
        note += f", source runs of {', '.join(f'{b:,}' for b in sorted(set(sources['steps'])))} steps"
    if set(targets["steps"]) != {paper.TARGET_STEPS} or len(seeds) < paper.SEEDS:
        return note + ". This is not the paper's scale: its numbers do not compare with the paper's."
    return note + "."


def format_intervals(table: pd.DataFrame, metrics: Sequence[str], keep: Sequence[str] = ("target", "label", "n_seeds"),
                     decimals: int = 1) -> pd.DataFrame:
    """Columns `keep`, then each metric as 'value [low, high]' strings ('' where the value is NaN)."""
    def cell(value: float, low: float, high: float) -> str:
        if pd.isna(value):
            return ""
        text = f"{value:,.{decimals}f}"
        return text if pd.isna(low) else f"{text} [{low:,.{decimals}f}, {high:,.{decimals}f}]"

    out = table[list(keep)].copy()
    for m in metrics:
        out[m] = [cell(v, lo, hi) for v, lo, hi in zip(table[m], table[f"{m}_low"], table[f"{m}_high"])]
    return out


def plot_omega_sweep(numeric: pd.DataFrame) -> Figure:
    """A metric against omega (omega_table_numeric of one target): per source count the across-seed
    mean with ±1 std error bars; the baseline as a horizontal line with a ±1 std band."""
    import matplotlib.pyplot as plt

    if numeric["target"].nunique() != 1:
        raise ConfigError("numeric must hold one target (omega_table_numeric)")
    target, metric = numeric["target"].iloc[0], numeric["metric"].iloc[0]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    transfer = numeric[numeric["kind"] == "transfer"]
    for column, rows in transfer.groupby("column", sort=True):
        rows = rows.sort_values("omega")
        ax.errorbar(rows["omega"], rows["mean"], yerr=rows["std"], marker="o", capsize=3, label=column)
    for _, row in numeric[numeric["kind"] == "baseline"].iterrows():
        ax.axhline(row["mean"], color="tab:green", label="Baseline")
        if not pd.isna(row["std"]):
            ax.axhspan(row["mean"] - row["std"], row["mean"] + row["std"], color="tab:green", alpha=0.15, linewidth=0)
    ax.set_title(f"{TASK_TITLES.get(target, target)}: {metric} return against ω")
    ax.set_xlabel("ω")
    ax.set_ylabel(f"{metric} episode return")
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def style_table(table: pd.DataFrame, decimals: int = 1):
    """A table for display: numbers rounded to `decimals` (whole-number columns without decimals,
    omegas as the paper writes them), missing values blank, no index. Returns a pandas Styler."""
    def number_format(column: str):
        if column.startswith("omega"):
            return _omega_label
        return "{:,.0f}" if (table[column].dropna() % 1 == 0).all() else f"{{:,.{decimals}f}}"

    formats = {c: number_format(c) for c in table.select_dtypes("number").columns}
    return table.style.format(formats, na_rep="").hide(axis="index")
