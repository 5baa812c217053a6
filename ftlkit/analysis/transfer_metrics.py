"""Transfer metrics (Taylor and Stone, 2009) per condition, and aggregates across targets (Agarwal et al., 2021)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from ftlkit import paper
from ftlkit.analysis.conditions import CONDITION_COLUMNS, KIND_ORDER, ordered_targets, row_label, sort_conditions
from ftlkit.analysis.curves import matches
from ftlkit.analysis.intervals import (
    BOOTSTRAP_METHOD,
    STATISTICS,
    T_METHOD,
    fraction_above,
    interval,
    mean_poi,
    pooled_iqm,
    t_interval,
)
from ftlkit.analysis.metrics import area_under_curve, final_performance, jumpstart, time_to_threshold
from ftlkit.analysis.paired import ALPHA, PAIRED, UNPAIRED, compare, holm
from ftlkit.errors import ConfigError

STRATIFIED_METHOD = f"{BOOTSTRAP_METHOD} (stratified)"  # the aggregates' intervals
GROUP_COLUMNS = ["kind", "plan", "omega", "omega_dynamics", "n_sources", "steps", "profile"]  # a condition, any target
_MATCH_COLUMNS = ["target", "task", "plan", "omega_dynamics", "n_sources", "source_tasks", "steps", "profile"]
COMPARED = {"jumpstart": "jumpstart_return", "auc": "auc", "final": "final"}  # a compared metric: its per-run column
# Holm's families: per target, the outcomes (AUC and final) together, the jumpstart (the step-0 policy) apart.
FAMILIES = {"jumpstart": "jumpstart", "auc": "outcome", "final": "outcome"}
COMPARISON_COLUMNS = [
    "label",
    "against",
    "metric",
    "test",
    "seeds",
    "n",
    "n_against",
    "mean",
    "sd",
    "mean_against",
    "sd_against",
    "difference",
    "difference_low",
    "difference_high",
    "difference_sd",
    "interval",
    "p",
    "p_floor",
    "family",
    "p_holm",
]
OMEGA0 = "ω 0"  # what a transfer is compared against, beside the baseline
_INTERVALS = {PAIRED: f"{T_METHOD} (paired differences)", UNPAIRED: "Welch t"}


def per_run_metrics(evals: pd.DataFrame, first_k: int = 1, window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """Per baseline and transfer run: jumpstart (and jumpstart_return), auc (normalised), final."""
    runs = evals[evals["kind"].isin(["baseline", "transfer"])]
    keys = ["run", "task"]
    per_run = jumpstart(runs, first_k)
    per_run = per_run.merge(area_under_curve(runs)[keys + ["auc"]], on=keys)
    return per_run.merge(final_performance(runs, window)[keys + ["final"]], on=keys)


def _conditions(per_run: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """(condition, its runs) for every condition of per_run, in the paper's order."""
    groups = [
        (dict(zip(CONDITION_COLUMNS, key)), group)
        for key, group in per_run.groupby(CONDITION_COLUMNS, dropna=False, sort=False)
    ]
    order = sort_conditions(pd.DataFrame([c for c, _ in groups]).assign(_i=range(len(groups))))["_i"]
    return [groups[i] for i in order]


def _matching(per_run: pd.DataFrame, condition: dict, kind: str, omega: float | None = None) -> pd.DataFrame:
    """The runs of the baseline (kind 'baseline') or of the transfer at omega that match a condition's target,
    budget and profile (and, for a transfer, its plan, source tasks and omega_dynamics)."""
    columns = ["task", "steps", "profile"] if kind == "baseline" else _MATCH_COLUMNS
    mask = (per_run["kind"] == kind).to_numpy().copy()
    for column in columns:
        mask &= matches(per_run[column], condition[column])
    if omega is not None:
        mask &= np.isclose(per_run["omega"].to_numpy(float), omega)
    return per_run[mask]


def _by_seed(runs: pd.DataFrame, column: str) -> pd.Series:
    """A metric of a condition's runs indexed by seed (one run a seed)."""
    repeated = sorted(set(runs["seed"][runs["seed"].duplicated()]))
    if repeated:
        raise ConfigError(f"evals holds several runs with seed(s) {repeated} of one condition; filter it first")
    return runs.set_index("seed")[column]


def _references(per_run: pd.DataFrame, condition: dict) -> dict[str, pd.DataFrame]:
    """What a transfer condition is compared against: the baseline, and the omega = 0 transfer of its source
    set and plan (not for omega 0 itself); each where it has runs."""
    references = {"baseline": _matching(per_run, condition, "baseline")}
    if condition["omega"] != 0:
        references[OMEGA0] = _matching(per_run, condition, "transfer", 0.0)
    return {name: runs for name, runs in references.items() if len(runs)}


def comparisons_table(
    evals: pd.DataFrame, first_k: int = 1, window: float = paper.FINAL_WINDOW, per_run: pd.DataFrame | None = None
) -> pd.DataFrame:
    """Each transfer condition against the baseline and against omega = 0, on jumpstart, AUC and final
    (COMPARED), one row per (condition, reference, metric) with the condition's columns and COMPARISON_COLUMNS:

    test, seeds, n       paired sign-flip on the seeds both ran (transfer seed k against baseline seed k), or the
                         unpaired permutation test where they share none (paired.compare)
    difference           the mean of the per-seed differences, with its 95% t interval (`interval` names it)
    p, p_floor           the test's two-sided p and the least p it can give at that n (2 / 2^n paired)
    family, p_holm       Holm's adjustment over a family of the table's comparisons on one target (FAMILIES:
                         those of AUC and final together, those of the jumpstart apart; family: their number)
    """
    per_run = per_run_metrics(evals, first_k, window) if per_run is None else per_run
    rows = []
    for condition, group in _conditions(per_run):
        if condition["kind"] != "transfer":
            continue
        for against, reference in _references(per_run, condition).items():
            for metric, column in COMPARED.items():
                result = compare(_by_seed(group, column), _by_seed(reference, column))
                rows.append(
                    {
                        **condition,
                        "label": row_label(condition),
                        "against": against,
                        "metric": metric,
                        **result,
                        "interval": _INTERVALS[result["test"].split(" (")[0]],
                    }
                )
    table = pd.DataFrame(rows, columns=CONDITION_COLUMNS + COMPARISON_COLUMNS)
    for _, family in table.groupby([table["target"], table["metric"].map(FAMILIES)], sort=False):
        table.loc[family.index, "family"] = int(family["p"].notna().sum())
        table.loc[family.index, "p_holm"] = holm(family["p"].to_numpy(float))
    return table


def _first_steps(evals: pd.DataFrame, thresholds: dict[str, float]) -> dict[tuple[str, str], float]:
    """Per (run, task): time_to_threshold at its task's threshold (NaN if never, or if the task has none)."""
    per_task = [time_to_threshold(rows, thresholds[task]) for task, rows in evals.groupby("task") if task in thresholds]
    firsts = pd.concat(per_task) if per_task else pd.DataFrame(columns=["run", "task", "time_to_threshold"])
    return dict(zip(zip(firsts["run"], firsts["task"]), firsts["time_to_threshold"]))


def restricted_mean_time(first: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """Each run's time to threshold censored at its budget: min(first step, budget), the budget if never (NaN)."""
    return np.where(np.isnan(first), budget, np.minimum(first, budget))


def median_time(first: np.ndarray, budget: np.ndarray) -> float:
    """The Kaplan-Meier median time to threshold, a run that never reaches it censored at its budget
    (scipy.stats.ecdf): NaN where fewer than half the runs reach it."""
    reached = ~np.isnan(first)
    if not reached.any():
        return math.nan
    cdf = stats.ecdf(stats.CensoredData(uncensored=first[reached], right=budget[~reached])).cdf
    above = cdf.quantiles[(cdf.probabilities >= 0.5) & np.isin(cdf.quantiles, first[reached])]
    return float(above[0]) if len(above) else math.nan


def transfer_metrics_table(
    evals: pd.DataFrame,
    first_k: int = 1,
    window: float = paper.FINAL_WINDOW,
    thresholds: dict[str, float] | None = None,
    n_boot: int = 10_000,
    seed: int = 0,
    statistic: str = "mean",
) -> pd.DataFrame:
    """Per baseline and transfer condition, over its seeds:

    seeds                   the seeds it ran
    jumpstart, auc, final   `statistic` (mean or iqm) of the per-run metric (per_run_metrics), with its 95%
                            interval (<m>_low, <m>_high): t for the mean, the seeded percentile bootstrap for
                            the iqm (`interval` names it)
    transfer_gain           the paired AUC gain over the baseline (comparisons_table) over the baseline's own
                            gain, its AUC minus its first evaluation (an untrained agent's return): 0 is no
                            transfer, 1 a gain as large as the baseline's learning; NaN where the baseline's
                            AUC is not above its start
    threshold               the task's return threshold: `thresholds[task]`, by default the baseline's mean final
    reached                 the seeds whose evaluation reaches it
    time_to_threshold       its restricted mean: a seed's first step at the threshold, or its budget if it never
                            gets there (censored), averaged, with its t interval (cut to [0, budget]);
                            time_to_threshold_median, the
                            Kaplan-Meier median (NaN where fewer than half the seeds reach it)
    negative_transfer       the metrics on which the transfer is below the baseline by its paired test (Holm's
                            p below paired.ALPHA; '' if none)
    """
    if statistic not in STATISTICS:
        raise ConfigError(f"statistic must be one of {tuple(STATISTICS)}, got {statistic!r}")
    stat = STATISTICS[statistic]
    per_run = per_run_metrics(evals, first_k, window)
    comparisons = comparisons_table(evals, first_k, window, per_run)
    base_final = per_run[per_run["kind"] == "baseline"].groupby("task")["final"].mean().to_dict()
    thresholds = {**base_final, **(thresholds or {})}
    first = _first_steps(evals[evals["run"].isin(per_run["run"])], thresholds)
    per_run = per_run.assign(first_step=[first.get(key, math.nan) for key in zip(per_run["run"], per_run["task"])])
    rows = []
    for condition, group in _conditions(per_run):
        row = {
            **condition,
            "label": row_label(condition),
            "n_seeds": len(group),
            "seeds": " ".join(map(str, sorted(group["seed"]))),
            "interval": T_METHOD if statistic == "mean" else BOOTSTRAP_METHOD,
        }
        for metric in COMPARED:
            values = group[metric].to_numpy(float)
            row[metric] = float(stat(values))
            low, high = t_interval(values) if statistic == "mean" else interval([values], stat, n_boot, seed)
            row[f"{metric}_low"], row[f"{metric}_high"] = float(low), float(high)
        own = comparisons[
            (comparisons["label"] == row["label"])
            & np.logical_and.reduce([matches(comparisons[c], condition[c]) for c in CONDITION_COLUMNS])
        ]
        row["transfer_gain"] = _transfer_gain(own, _matching(per_run, condition, "baseline"))
        budget = group["steps"].to_numpy(float)
        times = restricted_mean_time(group["first_step"].to_numpy(float), budget)
        row["threshold"] = thresholds.get(condition["task"], math.nan)
        row["reached"] = int(group["first_step"].notna().sum())
        row["time_to_threshold"] = float(times.mean())
        low, high = t_interval(times)  # within [0, budget], where every censored time lies
        row["time_to_threshold_low"], row["time_to_threshold_high"] = (
            float(max(float(low), 0)),
            float(min(float(high), budget.max())),
        )
        row["time_to_threshold_median"] = median_time(group["first_step"].to_numpy(float), budget)
        below = own[(own["against"] == "baseline") & (own["p_holm"] < ALPHA) & (own["difference"] < 0)]
        row["negative_transfer"] = ", ".join(below["metric"])
        rows.append(row)
    return pd.DataFrame(rows)


def _transfer_gain(comparisons: pd.DataFrame, baseline: pd.DataFrame) -> float:
    """The AUC gain over the baseline (paired) over the baseline's AUC above its first evaluation."""
    gain = comparisons[(comparisons["against"] == "baseline") & (comparisons["metric"] == "auc")]["difference"]
    learning = baseline["auc"].mean() - baseline["jumpstart_return"].mean() if len(baseline) else math.nan
    return float(gain.iloc[0] / learning) if len(gain) and learning > 0 else math.nan


def normalised_final(per_run: pd.DataFrame) -> pd.DataFrame:
    """per_run with 'score' = 1 + (final - b) / |b|, b the baseline's mean final on its task, budget and
    profile: 1 is the baseline's level, 2 a gain of the baseline's own size (for b > 0, final / b).
    A reward that is negative for poor play (the swing-up pendulums) gives b < 0: dividing by |b|
    keeps a better final a higher score. A task whose b is 0 cannot be normalised: its runs get NaN.
    """
    keys = ["task", "steps", "profile"]
    base = per_run[per_run["kind"] == "baseline"].groupby(keys, dropna=False)["final"].mean()
    merged = per_run.merge(base.rename("_base").reset_index(), on=keys, how="left")
    scale = merged["_base"].abs().where(merged["_base"] != 0)
    return merged.assign(score=1 + (merged["final"] - merged["_base"]) / scale).drop(columns="_base")


def _groups(per_run: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """(condition across targets, its runs), baseline last."""
    groups = [
        (dict(zip(GROUP_COLUMNS, key)), group)
        for key, group in per_run.groupby(GROUP_COLUMNS, dropna=False, sort=False)
    ]
    return sorted(
        groups,
        key=lambda g: (
            KIND_ORDER[g[0]["kind"]],
            str(g[0]["plan"]),
            g[0]["omega"],
            g[0]["n_sources"],
            g[0]["steps"],
            str(g[0]["profile"]),
        ),
    )


def _task_samples(group: pd.DataFrame, column: str) -> list[np.ndarray]:
    """One sample of `column` per task (tasks sorted), NaN dropped."""
    return [g[column].dropna().to_numpy(float) for _, g in sorted(group.groupby("task")) if g[column].notna().any()]


def aggregate_metrics(
    evals: pd.DataFrame, window: float = paper.FINAL_WINDOW, n_boot: int = 10_000, seed: int = 0
) -> pd.DataFrame:
    """Per condition across its targets (rliable's aggregates, stratified bootstrap over each target's runs;
    `interval` names it: at 3 to 5 runs a target it covers less than its 95%, tests/analysis/test_analysis_coverage):

    iqm_score       IQM of the baseline-normalised final return (normalised_final) of all its runs
    poi_baseline    probability of improvement over the baseline, averaged over targets
    poi_omega0      the same against omega = 0 of the same source set and plan
    targets         the targets it covers; score_targets those with a normalisable baseline
    """
    per_run = normalised_final(per_run_metrics(evals, window=window))
    rows = []
    for condition, group in _groups(per_run):
        row = {
            **condition,
            "label": row_label(condition),
            "n_runs": len(group),
            "targets": "+".join(ordered_targets(group["target"])),
            "interval": STRATIFIED_METHOD,
        }
        scores = _task_samples(group, "score")
        row["score_targets"] = "+".join(ordered_targets(group.loc[group["score"].notna(), "target"]))
        row["iqm_score"] = float(pooled_iqm(*scores)) if scores else math.nan
        row["iqm_score_low"], row["iqm_score_high"] = (
            map(float, interval(scores, pooled_iqm, n_boot, seed)) if scores else (math.nan, math.nan)
        )
        for name, omega in (("poi_baseline", None), ("poi_omega0", 0.0)):
            pairs = []
            if condition["kind"] == "transfer" and not (omega == 0 and condition["omega"] == 0):
                for _, task_runs in sorted(group.groupby(_MATCH_COLUMNS, dropna=False), key=lambda g: str(g[0])):
                    reference = dict(zip(_MATCH_COLUMNS, task_runs[_MATCH_COLUMNS].iloc[0]))
                    other = _matching(per_run, reference, "baseline" if omega is None else "transfer", omega)
                    if len(other):
                        pairs += [task_runs["final"].to_numpy(float), other["final"].to_numpy(float)]
            row[name] = float(mean_poi(*pairs)) if pairs else math.nan
            row[f"{name}_low"], row[f"{name}_high"] = (
                map(float, interval(pairs, mean_poi, n_boot, seed)) if pairs else (math.nan, math.nan)
            )
        rows.append(row)
    return pd.DataFrame(rows)


def performance_profile(
    evals: pd.DataFrame,
    window: float = paper.FINAL_WINDOW,
    taus: Sequence[float] | None = None,
    n_boot: int = 10_000,
    seed: int = 0,
) -> pd.DataFrame:
    """Per condition across targets and per tau: the fraction of runs whose baseline-normalised final return
    exceeds tau (a performance profile, Agarwal et al. 2021), with its stratified bootstrap interval."""
    per_run = normalised_final(per_run_metrics(evals, window=window))
    scores = per_run["score"].dropna()
    if taus is not None:
        grid = np.asarray(taus, dtype=float)
    else:
        grid = np.linspace(min(0.0, scores.min()), max(2.0, scores.max()), 41) if len(scores) else np.array([])
    rows = []
    for condition, group in _groups(per_run):
        samples = _task_samples(group, "score")
        if not samples or not len(grid):
            continue
        statistic = fraction_above(grid)
        low, high = interval(samples, statistic, n_boot, seed)
        label = row_label(condition)
        rows += [
            {
                **condition,
                "label": label,
                "tau": tau,
                "fraction": frac,
                "fraction_low": lo,
                "fraction_high": hi,
                "interval": STRATIFIED_METHOD,
            }
            for tau, frac, lo, hi in zip(grid, statistic(*samples), low, high)
        ]
    return pd.DataFrame(
        rows, columns=GROUP_COLUMNS + ["label", "tau", "fraction", "fraction_low", "fraction_high", "interval"]
    )
