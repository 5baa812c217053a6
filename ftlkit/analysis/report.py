"""The study report (notebooks/04_report.ipynb): every table by name, its first line, display helpers."""

from __future__ import annotations

from typing import Sequence

import pandas as pd

from ftlkit import paper
from ftlkit.analysis.comparison import comparison_table, paper_reference, paper_sweep
from ftlkit.analysis.conditions import RUN_CONDITION_COLUMNS, omega_label, ordered_targets
from ftlkit.analysis.intervals import STATISTICS
from ftlkit.analysis.metrics import METRICS
from ftlkit.analysis.plots import plot_learning_curves, plot_omega_sweep, plot_performance_profile, plot_source_curves
from ftlkit.analysis.tables import omega_table_numeric, paper_table_numeric, source_table
from ftlkit.analysis.transfer_metrics import aggregate_metrics, performance_profile, transfer_metrics_table
from ftlkit.errors import ConfigError


def _has_transfer(numeric: pd.DataFrame) -> bool:
    return bool((numeric["kind"] == "transfer").any())


def report_tables(
    evals: pd.DataFrame, omega: float = paper.HEADLINE_OMEGA, window: float = paper.FINAL_WINDOW,
    statistic: str = "mean", n_boot: int = 10_000, seed: int = 0,
) -> dict[str, pd.DataFrame]:
    """Every table of the study report, numeric, by name (the report writes each to tables/<name>.csv).

    <metric>_omega<w>    paper_table_numeric for w = omega and 0.0, metric overall and final
    sweep_<target>_<metric>   omega_table_numeric of each target with transfer runs
    transfer_metrics     transfer_metrics_table: jumpstart, AUC, final (`statistic` over seeds), transfer
                         ratio, probabilities of improvement, time to threshold, negative transfer
    aggregate_metrics    aggregate_metrics: IQM and probabilities of improvement across targets
    performance_profile  performance_profile of the baseline-normalised final return
    sources              source_table: each source run's first, final and best return on each of its tasks
    paper_<table>        comparison_table with each of the paper's tables that covers our runs,
                         restricted to our targets (and, for the sweeps, the paper's omegas)
    A table without transfer runs of ours is left out (sources needs only a source run). Every
    interval is seeded (seed): the same runs give the same tables.
    """
    if statistic not in STATISTICS:
        raise ConfigError(f"statistic must be one of {tuple(STATISTICS)}, got {statistic!r}")
    tables: dict[str, pd.DataFrame] = {}
    for w in dict.fromkeys((omega, 0.0)):
        for metric in METRICS:
            tables[f"{metric}_omega{omega_label(w)}"] = paper_table_numeric(evals, w, metric, window)
    targets = ordered_targets(evals.loc[evals["kind"] == "transfer", "target"])
    for target in targets:
        for metric in METRICS:
            tables[f"sweep_{target}_{metric}"] = omega_table_numeric(evals, target, metric, window)
    tables = {name: table for name, table in tables.items() if _has_transfer(table)}
    if targets:
        tables["transfer_metrics"] = transfer_metrics_table(
            evals, window=window, n_boot=n_boot, seed=seed, statistic=statistic)
        tables["aggregate_metrics"] = aggregate_metrics(evals, window, n_boot, seed)
        tables["performance_profile"] = performance_profile(evals, window, n_boot=n_boot, seed=seed)
    if (evals["kind"] == "source").any():
        tables["sources"] = source_table(evals, window)
    for name in paper.TABLES:
        ref = paper_reference(name)
        ours = tables.get(name) if not name.startswith("sweep_") else tables.get(f"{name}_overall")
        if ours is None:
            continue
        ours = ours[ours["omega"].isna() | ours["omega"].round(6).isin(ref["omega"].dropna().round(6))]
        compared = comparison_table(ours, name)
        tables[f"paper_{name}"] = compared[compared["target"].isin(ours["target"])].reset_index(drop=True)
    return tables


def sweep_tables(tables: dict[str, pd.DataFrame]) -> dict[str, tuple[str, str]]:
    """The sweep tables among report_tables' by name: (target, metric) of each sweep_<target>_<metric>."""
    return {name: (name.split("_")[1], name.split("_")[-1]) for name in tables if name.startswith("sweep_")}


def report_figures(evals: pd.DataFrame, tables: dict[str, pd.DataFrame], omega: float = paper.HEADLINE_OMEGA) -> dict:
    """Every figure of the study report by name (the report saves each to figures/<name>.png at plots.FIGURE_DPI),
    from its evals and its report_tables:

    learning_curves           the curves of omega, omega 0 and the baseline, one panel per target
    sweep_<target>_<metric>   plot_omega_sweep of each sweep table, beside the paper's Table 3 where it has one
    performance_profile       where the table has rows
    source_curves             where there are source runs
    """
    figures = {"learning_curves": plot_learning_curves(evals, omegas=sorted({omega, 0.0}), ncols=2)}
    for name, (target, metric) in sweep_tables(tables).items():
        figures[name] = plot_omega_sweep(tables[name], paper_sweep(target, metric))
    if len(tables.get("performance_profile", [])):
        figures["performance_profile"] = plot_performance_profile(tables["performance_profile"])
    if "sources" in tables:
        figures["source_curves"] = plot_source_curves(evals)
    return figures


def scale_note(runs: pd.DataFrame, evals: pd.DataFrame | None = None) -> str:
    """One line for the top of a report: the profiles, budgets and seeds of its runs, beside the paper's;
    given evals (load_evals), also the episodes per evaluation where they depart from the paper's."""
    if runs.empty:
        raise ConfigError("runs holds no runs (load_runs found no complete run folder)")
    targets = runs[runs["kind"] != "source"]
    sources = runs[runs["kind"] == "source"]
    profiles = ", ".join(sorted(map(str, set(runs["profile"]))))
    budgets = ", ".join(f"{b:,}" for b in sorted(set(targets["steps"]))) or "none"
    seeds = sorted(set(targets["seed"]))
    per_condition = targets.groupby(RUN_CONDITION_COLUMNS, dropna=False)["seed"].nunique()
    fewest, most = (int(per_condition.min()), int(per_condition.max())) if len(per_condition) else (0, 0)
    counted = f"{most} seed{'s' if most != 1 else ''}" if fewest == most else f"{fewest} to {most} seeds a condition"
    note = (f"Profile {profiles}: target runs of {budgets} environment steps (the paper: {paper.TARGET_STEPS:,}), "
            f"{counted} ({', '.join(map(str, seeds))}; the paper: {paper.SEEDS})")
    if len(sources):
        note += f", source runs of {', '.join(f'{b:,}' for b in sorted(set(sources['steps'])))} steps"
    episodes = sorted(set(evals["episodes"])) if evals is not None else [paper.EVAL_EPISODES]
    if episodes != [paper.EVAL_EPISODES]:
        note += (f". Each evaluation averages {' or '.join(map(str, episodes))} episodes, where the paper's protocol "
                 f"has {paper.EVAL_EPISODES}: a departure from the paper that cuts the variance of single episodes")
    if set(targets["steps"]) != {paper.TARGET_STEPS} or fewest < paper.SEEDS:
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


# The finding's columns (finding_table): a transfer_metrics column and its heading.
FINDING_COLUMNS = {"jumpstart": "jumpstart", "auc": "AUC", "final": "final",
                   "time_to_threshold": "steps to baseline's final", "poi_baseline": "P(> baseline)",
                   "poi_omega0": "P(> ω 0)"}


def finding_table(metrics: pd.DataFrame) -> str:
    """A report's transfer metrics (tables/transfer_metrics.csv) as a Markdown table for a README: per
    condition each metric as 'value [95% interval]', the seeds that never reach the threshold named."""
    probabilities = [m for m in FINDING_COLUMNS if m.startswith("poi_")]
    returns = [m for m in FINDING_COLUMNS if m not in probabilities]
    cells = pd.concat([format_intervals(metrics, returns, keep=(), decimals=0),
                       format_intervals(metrics, probabilities, keep=(), decimals=2)], axis=1)[list(FINDING_COLUMNS)]
    never = [f" ({n} of {seeds} never)" if n else "" for n, seeds in zip(metrics["never_reached"], metrics["n_seeds"])]
    cells["time_to_threshold"] = (cells["time_to_threshold"] + never).str.lstrip()
    several_sources = metrics.loc[metrics["kind"] == "transfer", "n_sources"].nunique() > 1

    def condition(row) -> str:
        if row["kind"] != "transfer":
            return str(row["kind"])
        label = f"ω {omega_label(row['omega'])}" + (f", {int(row['n_sources'])} tasks" if several_sources else "")
        return label if row["plan"] == "paper" else f"{label} ({row['plan']})"

    several = metrics["target"].nunique() > 1
    head = (["target"] if several else []) + ["condition", "seeds", *FINDING_COLUMNS.values()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (_, row), (_, formatted) in zip(metrics.iterrows(), cells.iterrows()):
        first = ([row["target"]] if several else []) + [condition(row), str(int(row["n_seeds"]))]
        lines.append("| " + " | ".join(first + list(formatted)) + " |")
    return "\n".join(lines)


def style_table(table: pd.DataFrame, decimals: int = 1):
    """A table for display: numbers rounded to `decimals` (whole-number columns without decimals,
    omegas as the paper writes them), missing values blank, no index. Returns a pandas Styler."""
    def number_format(column: str):
        if column.startswith("omega"):
            return omega_label
        return "{:,.0f}" if (table[column].dropna() % 1 == 0).all() else f"{{:,.{decimals}f}}"

    formats = {c: number_format(c) for c in table.select_dtypes("number").columns}
    return table.style.format(formats, na_rep="").hide(axis="index")
