"""The study report (notebooks/04_report.ipynb): every table by name, its first line, display helpers."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from ftlkit import paper
from ftlkit.analysis.comparison import comparison_table, paper_reference, paper_sweep
from ftlkit.analysis.conditions import RUN_CONDITION_COLUMNS, omega_label, ordered_targets
from ftlkit.analysis.intervals import STATISTICS
from ftlkit.analysis.load import load_runs
from ftlkit.analysis.metrics import METRICS
from ftlkit.analysis.paired import PAIRED
from ftlkit.analysis.plots import (
    TASK_TITLES,
    plot_learning_curves,
    plot_omega_sweep,
    plot_performance_profile,
    plot_source_curves,
)
from ftlkit.analysis.tables import format_number, omega_table_numeric, paper_table_numeric, source_table
from ftlkit.analysis.transfer_metrics import (
    aggregate_metrics,
    comparisons_table,
    performance_profile,
    transfer_metrics_table,
)
from ftlkit.errors import ConfigError
from ftlkit.transfer.plans import DEFAULT_PLAN


def _has_transfer(numeric: pd.DataFrame) -> bool:
    return bool((numeric["kind"] == "transfer").any())


def report_tables(
    evals: pd.DataFrame,
    omega: float = paper.HEADLINE_OMEGA,
    window: float = paper.FINAL_WINDOW,
    statistic: str = "mean",
    n_boot: int = 10_000,
    seed: int = 0,
) -> dict[str, pd.DataFrame]:
    """Every table of the study report, numeric, by name (the report writes each to tables/<name>.csv).

    <metric>_omega<w>    paper_table_numeric for w = omega and 0.0, metric overall and final
    sweep_<target>_<metric>   omega_table_numeric of each target with transfer runs
    transfer_metrics     transfer_metrics_table: jumpstart, AUC, final (`statistic` over seeds), transfer
                         gain, time to threshold (censored at the budget), negative transfer
    comparisons          comparisons_table: each transfer against the baseline and omega 0, paired by seed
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
            evals, window=window, n_boot=n_boot, seed=seed, statistic=statistic
        )
        tables["comparisons"] = comparisons_table(evals, window=window)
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


TABLE_TITLES = {
    "transfer_metrics": "Transfer metrics per condition",
    "comparisons": "Each transfer against the baseline and ω 0, paired by seed",
    "aggregate_metrics": "Aggregates across targets",
    "performance_profile": "Performance profile",
    "sources": "The source runs on their tasks",
}


def table_title(name: str) -> str:
    """A report table's heading, from its name (report_tables): 'Final return at ω = 0.2',
    'HalfCheetah: overall return against ω', 'The paper beside ours: ...'."""
    if name in TABLE_TITLES:
        return TABLE_TITLES[name]
    if name.startswith("paper_sweep_"):
        target = name.removeprefix("paper_sweep_")
        return f"The paper beside ours: {TASK_TITLES.get(target, target)}, overall return against ω (Table 3)"
    if name.startswith("paper_"):
        ours = table_title(name.removeprefix("paper_"))
        return f"The paper beside ours: {ours[0].lower()}{ours[1:]}"
    if name.startswith("sweep_"):
        ((target, metric),) = sweep_tables({name: None}).values()
        return f"{TASK_TITLES.get(target, target)}: {metric} return against ω"
    metric, _, omega = name.partition("_omega")
    if metric in METRICS and omega:
        return f"{metric.capitalize()} return at ω = {omega}"
    raise ConfigError(f"table {name!r} is not one of the report's (report_tables)")


def report_figures(evals: pd.DataFrame, tables: dict[str, pd.DataFrame], omega: float = paper.HEADLINE_OMEGA) -> dict:
    """Every figure of the study report by name (the report saves each to figures/<name>.png at plots.FIGURE_DPI),
    from its evals and its report_tables:

    learning_curves           the curves of omega, omega 0 and the baseline, one panel per target
    sweep_<target>_<metric>   plot_omega_sweep of each sweep table, beside the paper's (comparison.paper_sweep)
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
    note = (
        f"Profile {profiles}: target runs of {budgets} environment steps (the paper: {paper.TARGET_STEPS:,}), "
        f"{counted} ({', '.join(map(str, seeds))}; the paper: {paper.SEEDS})"
    )
    if len(sources):
        note += f", source runs of {', '.join(f'{b:,}' for b in sorted(set(sources['steps'])))} steps"
    episodes = sorted(set(evals["episodes"])) if evals is not None else [paper.EVAL_EPISODES]
    if episodes != [paper.EVAL_EPISODES]:
        note += (
            f". Each evaluation averages {' or '.join(map(str, episodes))} episodes, where the paper's protocol "
            f"has {paper.EVAL_EPISODES}: a departure from the paper that cuts the variance of single episodes"
        )
    if set(targets["steps"]) != {paper.TARGET_STEPS} or fewest < paper.SEEDS:
        return note + ". This is not the paper's scale: its numbers do not compare with the paper's."
    return note + "."


def format_intervals(
    table: pd.DataFrame, metrics: Sequence[str], keep: Sequence[str] = ("target", "label", "n_seeds"), decimals: int = 1
) -> pd.DataFrame:
    """Columns `keep`, then each metric as 'value [low, high]' strings ('' where the value is NaN)."""

    def cell(value: float, low: float, high: float) -> str:
        if pd.isna(value):
            return ""
        text = format_number(value, decimals)
        return text if pd.isna(low) else f"{text} [{format_number(low, decimals)}, {format_number(high, decimals)}]"

    out = table[list(keep)].copy()
    for m in metrics:
        out[m] = [cell(v, lo, hi) for v, lo, hi in zip(table[m], table[f"{m}_low"], table[f"{m}_high"])]
    return out


def format_p(p: float) -> str:
    """A p value: 4 decimals below 0.1 (0.0625, the least p of 5 paired seeds, reads whole), else 2; '' if NaN."""
    return "" if pd.isna(p) else f"{p:.4f}" if p < 0.1 else f"{p:.2f}"


def _condition_name(row: pd.Series, several_sources: bool) -> str:
    """A finding's name of a condition: 'ω 0.2' (with its source count where a study has several), 'baseline'."""
    if row["kind"] != "transfer":
        return str(row["kind"])
    label = f"ω {omega_label(row['omega'])}" + (f", {int(row['n_sources'])} tasks" if several_sources else "")
    return label if row["plan"] == DEFAULT_PLAN else f"{label} ({row['plan']})"


def _seed_span(seeds: str) -> str:
    """Seeds as a finding writes them: a run of 3 or more consecutive seeds as '0-4' ('3 4 5 against 0 1 2':
    '3-5 against 0-2')."""

    def span(part: str) -> str:
        numbers = [int(n) for n in part.split()]
        consecutive = len(numbers) > 2 and numbers == list(range(numbers[0], numbers[-1] + 1))
        return f"{numbers[0]}-{numbers[-1]}" if consecutive else part

    return " against ".join(span(part) for part in str(seeds).split(" against "))


def _markdown(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return "\n".join(lines + ["| " + " | ".join(row) + " |" for row in rows])


# The finding's per-condition columns (finding_table): a transfer_metrics column and its heading.
FINDING_COLUMNS = {
    "jumpstart": "jumpstart",
    "auc": "AUC",
    "final": "final",
    "time_to_threshold": "steps to baseline's final (seeds reaching it)",
}


def finding_table(metrics: pd.DataFrame) -> str:
    """A report's transfer metrics (tables/transfer_metrics.csv) as a Markdown table: per condition each metric
    as 'value [95% interval]'; the steps to the threshold as their restricted mean (a seed that never reaches it
    counts its budget) with the seeds that reach it."""
    cells = format_intervals(metrics, list(FINDING_COLUMNS), keep=(), decimals=0)
    reached = [f" ({r} of {n})" for r, n in zip(metrics["reached"], metrics["n_seeds"])]
    cells["time_to_threshold"] = cells["time_to_threshold"] + reached
    several_sources = metrics.loc[metrics["kind"] == "transfer", "n_sources"].nunique() > 1
    several = metrics["target"].nunique() > 1
    head = (["target"] if several else []) + ["condition", "seeds", *FINDING_COLUMNS.values()]
    rows = [
        ([row["target"]] if several else [])
        + [_condition_name(row, several_sources), str(int(row["n_seeds"]))]
        + list(formatted)
        for (_, row), (_, formatted) in zip(metrics.iterrows(), cells.iterrows())
    ]
    return _markdown(head, rows)


def comparison_finding(comparisons: pd.DataFrame) -> str:
    """A report's comparisons (tables/comparisons.csv) as a Markdown table: per transfer condition and what it is
    compared against, the test where some are unpaired (paired or unpaired), its seeds and least possible p, and
    per metric the mean difference [95% t interval] beside 'p (Holm's p)'."""
    metrics = list(dict.fromkeys(comparisons["metric"]))
    several_sources = comparisons["n_sources"].nunique() > 1
    several = comparisons["target"].nunique() > 1
    unpaired = not comparisons["test"].str.startswith(PAIRED).all()  # else every row is paired: no test column
    head = (
        (["target"] if several else [])
        + ["condition", "against"]
        + (["test"] if unpaired else [])
        + ["seeds", "least p"]
    )
    for metric in metrics:
        head += [f"Δ {FINDING_COLUMNS[metric]}", "p (Holm)"]
    rows = []
    for _, group in comparisons.groupby(["target", "label", "against"], sort=False):
        first = group.iloc[0]
        row = ([first["target"]] if several else []) + [_condition_name(first, several_sources), str(first["against"])]
        row += ([first["test"].split(" ")[0]] if unpaired else []) + [
            _seed_span(first["seeds"]),
            format_p(first["p_floor"]),
        ]
        for metric in metrics:
            c = group[group["metric"] == metric].iloc[0]
            row += [
                format_intervals(
                    group[group["metric"] == metric].rename(columns=lambda n: n.replace("difference", "d")),
                    ["d"],
                    keep=(),
                    decimals=0,
                )["d"].iloc[0],
                "" if pd.isna(c["p"]) else f"{format_p(c['p'])} ({format_p(c['p_holm'])})",  # one pair: no test
            ]
        rows.append(row)
    return _markdown(head, rows)


def read_finding(root: str | os.PathLike) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """A rendered report's transfer metrics and comparisons (tables/*.csv), with a note for each comparison that
    fell back to the unpaired test. A ConfigError naming root where it is not a study, its report is not
    rendered, it has nothing to compare, or its conditions have one seed each."""
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"root: {root} is not a folder")
    if load_runs(root).empty:
        raise ConfigError(
            f"root: {root} holds no complete run folder (params.yaml, eval.csv and done): it is not a study"
        )
    paths = [root / "tables" / f"{name}.csv" for name in ("transfer_metrics", "comparisons")]
    for path in paths:
        if not path.is_file():
            raise ConfigError(
                f"root: {root} has no tables/{path.name}; render its report first "
                f"(python -m ftlkit report --profile PROFILE --root {root})"
            )
    metrics, comparisons = (pd.read_csv(path) for path in paths)
    if comparisons.empty:
        raise ConfigError(
            f"root: {root} has no comparison: it needs transfer runs and a baseline or an omega 0 "
            "transfer to compare them with"
        )
    if metrics["n_seeds"].max() < 2:
        raise ConfigError(
            f"root: {root}: every condition has 1 seed; a comparison needs 2 or more of each (the grid section's seeds)"
        )
    unpaired = comparisons[~comparisons["test"].str.startswith(PAIRED)].drop_duplicates(["target", "label", "against"])
    notes = [
        f"{row['label']} against {row['against']} ({row['target']}) shares no seed ({row['seeds']}): "
        f"compared unpaired ({row['test']} test)"
        for _, row in unpaired.iterrows()
    ]
    return metrics, comparisons, notes


P_COLUMNS = ("p", "p_floor", "p_holm")  # p values, shown by format_p


def style_table(table: pd.DataFrame, decimals: int = 1):
    """A table for display: numbers rounded to `decimals` (whole-number columns without decimals, omegas as the
    paper writes them, p values by format_p, no '-0'), missing values blank, no index. Returns a pandas Styler."""

    def number_format(column: str):
        if column.startswith("omega"):
            return omega_label
        if column in P_COLUMNS:
            return format_p
        whole = (table[column].dropna() % 1 == 0).all()
        return lambda value: format_number(value, 0 if whole else decimals)

    formats = {c: number_format(c) for c in table.select_dtypes("number").columns}
    return table.style.format(formats, na_rep="").hide(axis="index")
