"""Tables, learning curves and transfer metrics from a study's run folders (torch-free), along the
pipeline of the report; every name below is importable from ftlkit.analysis itself.

load           loading the run folders (ftlkit.training.run_files) below a root
    load_runs(root, complete_only=True)        one row per run (RUN_COLUMNS)
    load_evals(root, complete_only=True)       one row per (run, task, step); return averaged over episodes
metrics        per-run metrics: one row per (run, task), with the run columns
    overall_performance(evals)                 mean of all evaluation returns (paper: "average episode return")
    final_performance(evals, window)           mean of the evaluations in the last `window` steps (boundaries;
                                               default paper.FINAL_WINDOW)
    jumpstart(evals, first_k=1)                mean of the first k evaluations, and its excess over the baseline's
    area_under_curve(evals)                    trapezoid area over steps / step span (return units)
    time_to_threshold(evals, threshold)        first step with return >= threshold (NaN if never; the tables
                                               censor it at the budget)
conditions     condition_label(kind, omega, n_sources, ...) and the paper's order of conditions
tables         the paper's tables
    condition_summary(evals, metric, window)   per condition: across-seed mean, std, pooled std, n_seeds
    pooled_std(evals, metric, window)          the authors' std, pooled over seeds and time points
    paper_table_numeric(evals, omega, ...)     long table behind the omega = 0.2 / 0.0 tables
    omega_table_numeric(evals, target, ...)    long table behind an omega-sweep table
    format_table(numeric, rows, std, decimals) wide 'mean ± std' strings from a long table: rows 'target'
                                               (a paper table), 'omega' (an omega-sweep table)
    source_table(evals, window)                per source run and task: first, final and best return
comparison     the paper's own numbers (ftlkit.paper, paper_results.csv)
    paper_reference(table=None)                the paper's tables
    paper_sweep(target, metric)                the paper's numbers of a target against omega: Table 3, else
                                               its main tables' omegas 0.0 and 0.2
    comparison_table(ours_numeric, table)      ours beside the paper's, with a note per row
curves         seed_curves(evals), learning_curves(evals): per seed, and mean and std across seeds
intervals      t_interval(values), welch_interval(x, y)   Student's and Welch's t intervals (the means')
               interval(samples, statistic, ...)   seeded percentile bootstrap (scipy.stats.bootstrap),
                                                   stratified over several samples (the IQM's, the aggregates')
               iqm(values), probability_of_improvement(x, y)
paired         comparisons over matched seeds
    sign_flip_p(d), sign_flip_floor(n)         exact sign-flip test of per-seed differences; its least p 2 / 2^n
    permutation_p(x, y), permutation_floor     the unpaired exact permutation test, where no seed matches
    holm(p), compare(x, y)                     Holm's adjustment; one comparison of two seed-indexed samples
power          the seeds a comparison needs, by simulating the test the tables use
    power_at, seeds_needed                     simulated power at n seeds; the fewest seeds for power 0.8
    study_power(comparisons), paper_power()    per comparison of a report, of the paper's tables
transfer_metrics   transfer metrics (Taylor and Stone, 2009) and aggregates (Agarwal et al., 2021)
    per_run_metrics(evals, first_k, window)    per run: jumpstart, auc, final
    comparisons_table(evals, ...)              each transfer against the baseline and omega 0 on jumpstart,
                                               AUC and final: paired difference, t interval, p, Holm's p
    transfer_metrics_table(evals, ...)         per condition over seeds, with t intervals: jumpstart, AUC,
                                               final, transfer gain, time to threshold (censored at the
                                               budget), negative-transfer flags
    aggregate_metrics(evals, ...)              per condition across targets: IQM of the baseline-
                                               normalised final, probabilities of improvement
    performance_profile(evals, ...)            fraction of runs above each tau, with bands
plots          figures (matplotlib)
    plot_learning_curves(evals, ...)           one panel per target, mean ± 1 std band and each seed
    plot_policy_evaluation(curves, final)      runs' eval curves beside their final and a random policy
    plot_performance_profile(profile), plot_omega_sweep(numeric), plot_source_curves(evals)
report         the study report (notebooks/04_report.ipynb)
    report_tables(evals, omega, window, ...)   every table of the report by name, numeric
    sweep_tables(tables)                       its sweep tables' names, each with (target, metric)
    report_figures(evals, tables, omega)       every figure of the report by name
    scale_note(runs)                           the report's first line: profiles, budgets and seeds
    table_title(name)                          a report table's heading, from its name
    format_intervals(table, metrics)           'value [low, high]' strings for display
    finding_table(metrics)                     transfer metrics as a Markdown table (docs/findings.md's)
    comparison_finding(comparisons)            the paired comparisons as a Markdown table (docs/findings.md's)
    read_finding(root)                         a rendered report's two tables, checked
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

from ftlkit import paper
from ftlkit.analysis import power
from ftlkit.analysis.comparison import IDP_NOTE, comparison_table, paper_reference, paper_sweep
from ftlkit.analysis.conditions import CONDITION_COLUMNS, condition_label
from ftlkit.analysis.curves import learning_curves, seed_curves
from ftlkit.analysis.intervals import (
    CI,
    STATISTICS,
    interval,
    iqm,
    probability_of_improvement,
    t_interval,
    welch_interval,
)
from ftlkit.analysis.load import KINDS, RUN_COLUMNS, load_evals, load_runs
from ftlkit.analysis.metrics import (
    METRICS,
    area_under_curve,
    final_performance,
    jumpstart,
    overall_performance,
    time_to_threshold,
)
from ftlkit.analysis.paired import ALPHA, compare, holm, permutation_floor, permutation_p, sign_flip_floor, sign_flip_p
from ftlkit.analysis.plots import (
    FIGURE_DPI,
    TASK_TITLES,
    plot_learning_curves,
    plot_omega_sweep,
    plot_performance_profile,
    plot_policy_evaluation,
    plot_source_curves,
)
from ftlkit.analysis.report import (
    comparison_finding,
    finding_table,
    format_intervals,
    read_finding,
    report_figures,
    report_tables,
    scale_note,
    style_table,
    sweep_tables,
    table_title,
)
from ftlkit.analysis.tables import (
    SOURCE_COLUMNS,
    TABLE_COLUMNS,
    condition_summary,
    format_cell,
    format_number,
    format_table,
    omega_table_numeric,
    paper_table_numeric,
    pooled_std,
    source_table,
)
from ftlkit.analysis.transfer_metrics import (
    GROUP_COLUMNS,
    aggregate_metrics,
    comparisons_table,
    normalised_final,
    per_run_metrics,
    performance_profile,
    transfer_metrics_table,
)
from ftlkit.training.run_files import EVAL_COLUMNS

# The paper's facts under the names this module gave them before ftlkit.paper held them.
PAPER_TARGETS, PAPER_SOURCE_SETS, PAPER_TABLES = paper.TARGETS, paper.SOURCE_SETS, paper.TABLES
PAPER_RESULTS, PAPER_STEPS, PAPER_SEEDS = paper.RESULTS, paper.TARGET_STEPS, paper.SEEDS

__all__ = [
    "paper",
    "IDP_NOTE",
    "comparison_table",
    "paper_reference",
    "paper_sweep",
    "CONDITION_COLUMNS",
    "condition_label",
    "learning_curves",
    "seed_curves",
    "power",
    "CI",
    "STATISTICS",
    "interval",
    "iqm",
    "probability_of_improvement",
    "t_interval",
    "welch_interval",
    "ALPHA",
    "compare",
    "holm",
    "permutation_floor",
    "permutation_p",
    "sign_flip_floor",
    "sign_flip_p",
    "KINDS",
    "RUN_COLUMNS",
    "load_evals",
    "load_runs",
    "METRICS",
    "area_under_curve",
    "final_performance",
    "jumpstart",
    "overall_performance",
    "time_to_threshold",
    "FIGURE_DPI",
    "TASK_TITLES",
    "plot_learning_curves",
    "plot_omega_sweep",
    "plot_performance_profile",
    "plot_policy_evaluation",
    "plot_source_curves",
    "comparison_finding",
    "finding_table",
    "format_intervals",
    "read_finding",
    "report_figures",
    "report_tables",
    "scale_note",
    "style_table",
    "sweep_tables",
    "table_title",
    "SOURCE_COLUMNS",
    "TABLE_COLUMNS",
    "condition_summary",
    "format_cell",
    "format_number",
    "format_table",
    "omega_table_numeric",
    "paper_table_numeric",
    "pooled_std",
    "source_table",
    "GROUP_COLUMNS",
    "aggregate_metrics",
    "comparisons_table",
    "normalised_final",
    "per_run_metrics",
    "performance_profile",
    "transfer_metrics_table",
    "EVAL_COLUMNS",
]  # the names above, this package's public interface
