"""Transfer metrics (Taylor and Stone, 2009) per condition, and aggregates across targets (Agarwal et al., 2021)."""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from ftlkit.analysis.conditions import CONDITION_COLUMNS, KIND_ORDER, row_label, ordered_targets, sort_conditions
from ftlkit.analysis.curves import matches
from ftlkit.analysis.intervals import (STATISTICS, fraction_above, mean_poi, pooled_iqm, ratio_of_means, interval,
                                       probability_of_improvement)
from ftlkit.analysis.metrics import per_run_metric, area_under_curve, final_performance, jumpstart, time_to_threshold
from ftlkit import paper
from ftlkit.errors import ConfigError

GROUP_COLUMNS = ["kind", "plan", "omega", "omega_dynamics", "n_sources", "steps", "profile"]  # a condition, any target
_MATCH_COLUMNS = ["target", "task", "plan", "omega_dynamics", "n_sources", "source_tasks", "steps", "profile"]


def per_run_metrics(evals: pd.DataFrame, first_k: int = 1, window: float = paper.FINAL_WINDOW) -> pd.DataFrame:
    """Per baseline and transfer run: jumpstart (and jumpstart_return), auc (normalised), auc_raw, final."""
    runs = evals[evals["kind"].isin(["baseline", "transfer"])]
    keys = ["run", "task"]
    per_run = jumpstart(runs, first_k)
    per_run = per_run.merge(area_under_curve(runs)[keys + ["auc"]], on=keys)
    raw = per_run_metric(runs, "auc_raw", lambda c: float(np.trapezoid(c["return"], c["step"])))
    per_run = per_run.merge(raw[keys + ["auc_raw"]], on=keys)
    return per_run.merge(final_performance(runs, window)[keys + ["final"]], on=keys)


def _conditions(per_run: pd.DataFrame) -> list[tuple[dict, pd.DataFrame]]:
    """(condition, its runs) for every condition of per_run, in the paper's order."""
    groups = [(dict(zip(CONDITION_COLUMNS, key)), group)
              for key, group in per_run.groupby(CONDITION_COLUMNS, dropna=False, sort=False)]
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


def _first_steps(evals: pd.DataFrame, thresholds: dict[str, float]) -> dict[tuple[str, str], float]:
    """Per (run, task): time_to_threshold at its task's threshold (NaN if never, or if the task has none)."""
    per_task = [time_to_threshold(rows, thresholds[task]) for task, rows in evals.groupby("task") if task in thresholds]
    firsts = pd.concat(per_task) if per_task else pd.DataFrame(columns=["run", "task", "time_to_threshold"])
    return dict(zip(zip(firsts["run"], firsts["task"]), firsts["time_to_threshold"]))


def transfer_metrics_table(
    evals: pd.DataFrame,
    first_k: int = 1,
    window: float = paper.FINAL_WINDOW,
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
    time_to_threshold       mean first step reaching it over the seeds that do (its interval resamples those seeds);
                            never_reached: the seeds that do not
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
        row = {**condition, "label": row_label(condition), "n_seeds": len(group)}
        for metric in ("jumpstart", "auc", "final"):
            values = group[metric].to_numpy(float)
            row[metric] = float(stat(values))
            row[f"{metric}_low"], row[f"{metric}_high"] = map(float, interval([values], stat, n_boot, seed))
        baseline = _matching(per_run, condition, "baseline")
        omega0 = _matching(per_run, condition, "transfer", 0.0)
        comparisons = {
            "transfer_ratio": (ratio_of_means, "auc_raw", baseline),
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
        reached = steps.dropna().to_numpy(float)
        row["threshold"] = thresholds.get(condition["task"], math.nan)
        row["time_to_threshold"] = float(reached.mean()) if len(reached) else math.nan
        row["time_to_threshold_low"], row["time_to_threshold_high"] = (
            map(float, interval([reached], STATISTICS["mean"], n_boot, seed)) if len(reached) else (math.nan, math.nan))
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
    groups = [(dict(zip(GROUP_COLUMNS, key)), group)
              for key, group in per_run.groupby(GROUP_COLUMNS, dropna=False, sort=False)]
    return sorted(groups, key=lambda g: (KIND_ORDER[g[0]["kind"]], str(g[0]["plan"]), g[0]["omega"],
                                         g[0]["n_sources"], g[0]["steps"], str(g[0]["profile"])))


def _task_samples(group: pd.DataFrame, column: str) -> list[np.ndarray]:
    """One sample of `column` per task (tasks sorted), NaN dropped."""
    return [g[column].dropna().to_numpy(float) for _, g in sorted(group.groupby("task")) if g[column].notna().any()]


def aggregate_metrics(evals: pd.DataFrame, window: float = paper.FINAL_WINDOW, n_boot: int = 10_000,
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
        row = {**condition, "label": row_label(condition), "n_runs": len(group),
               "targets": "+".join(ordered_targets(group["target"]))}
        scores = _task_samples(group, "score")
        row["score_targets"] = "+".join(ordered_targets(group.loc[group["score"].notna(), "target"]))
        row["iqm_score"] = float(pooled_iqm(*scores)) if scores else math.nan
        row["iqm_score_low"], row["iqm_score_high"] = (
            map(float, interval(scores, pooled_iqm, n_boot, seed)) if scores else (math.nan, math.nan))
        for name, omega in (("poi_baseline", None), ("poi_omega0", 0.0)):
            pairs = []
            if condition["kind"] == "transfer" and not (omega == 0 and condition["omega"] == 0):
                for (_, task_runs) in sorted(group.groupby(_MATCH_COLUMNS, dropna=False), key=lambda g: str(g[0])):
                    reference = dict(zip(_MATCH_COLUMNS, task_runs[_MATCH_COLUMNS].iloc[0]))
                    other = _matching(per_run, reference, "baseline" if omega is None else "transfer", omega)
                    if len(other):
                        pairs += [task_runs["final"].to_numpy(float), other["final"].to_numpy(float)]
            row[name] = float(mean_poi(*pairs)) if pairs else math.nan
            row[f"{name}_low"], row[f"{name}_high"] = (
                map(float, interval(pairs, mean_poi, n_boot, seed)) if pairs else (math.nan, math.nan))
        rows.append(row)
    return pd.DataFrame(rows)


def performance_profile(evals: pd.DataFrame, window: float = paper.FINAL_WINDOW, taus: Sequence[float] | None = None,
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
        statistic = fraction_above(taus)
        low, high = interval(samples, statistic, n_boot, seed)
        label = row_label(condition)
        rows += [{**condition, "label": label, "tau": tau, "fraction": frac, "fraction_low": lo, "fraction_high": hi}
                 for tau, frac, lo, hi in zip(taus, statistic(*samples), low, high)]
    return pd.DataFrame(rows, columns=GROUP_COLUMNS + ["label", "tau", "fraction", "fraction_low", "fraction_high"])
