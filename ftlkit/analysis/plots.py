"""Figures (matplotlib, imported where a figure is drawn: the tables never need a plotting backend)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ftlkit.analysis.conditions import CONDITION_COLUMNS, omega_label, ordered_targets
from ftlkit.analysis.curves import learning_curves, matches, seed_curves
from ftlkit.errors import ConfigError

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
FIGURE_DPI = 150  # the report's figures/<name>.png and `evaluate --plot`'s
# Learning curves, in inches: the figure's least width, a page's, so that every seed's thin
# line reads even in one panel; a panel's least width and its height.
CURVES_WIDTH, PANEL_WIDTH, PANEL_HEIGHT = 13.0, 5.5, 5.0


def steps_axis(axis) -> None:
    """Environment steps as 0, 20k, 1M (matplotlib's EngFormatter), at most 6 ticks: long numbers do not crowd."""
    from matplotlib.ticker import EngFormatter, MaxNLocator

    axis.set_major_locator(MaxNLocator(nbins=6))
    axis.set_major_formatter(EngFormatter(places=0, sep=""))


def _label_panel(ax, task: str, xlabel: str = "environment steps", legend: str = "small") -> None:
    """A task panel's title, axis labels (steps by steps_axis) and legend."""
    ax.set_title(TASK_TITLES.get(task, task))
    ax.set_xlabel(xlabel)
    steps_axis(ax.xaxis)
    ax.set_ylabel("episode return")
    ax.legend(fontsize=legend)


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
    available = ordered_targets(curves["target"])
    targets = available if targets is None else list(targets)
    if not targets:
        raise ConfigError("evals holds no baseline or transfer runs to plot")
    unknown = sorted(set(targets) - set(available))
    if unknown:
        raise ConfigError(f"targets {unknown} have no runs to plot")
    all_omegas = sorted(set(curves["omega"].dropna()))
    ncols = min(ncols, len(targets))
    nrows = math.ceil(len(targets) / ncols)
    size = (max(CURVES_WIDTH, PANEL_WIDTH * ncols), PANEL_HEIGHT * nrows)
    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False)
    for ax, target in zip(axes.flat, targets):
        for key, curve in curves[curves["target"] == target].groupby(CONDITION_COLUMNS, dropna=False, sort=False):
            condition = dict(zip(CONDITION_COLUMNS, key))
            color, linestyle = _curve_style(condition["kind"], condition["omega"], condition["n_sources"], all_omegas)
            low, high = curve["mean"] - curve["std"], curve["mean"] + curve["std"]
            ax.plot(curve["step"], curve["mean"], color=color, linestyle=linestyle, label=curve["group"].iloc[0])
            ax.fill_between(curve["step"], low, high, color=color, alpha=0.2, linewidth=0)
            if per_seed:
                runs = seeds[np.logical_and.reduce([matches(seeds[c], condition[c]) for c in CONDITION_COLUMNS])]
                for _, run in runs.groupby("run", sort=True):
                    ax.plot(run["step"], run["return"], color=color, linestyle=linestyle, linewidth=0.6, alpha=0.5)
        _label_panel(ax, target)
    for ax in axes.flat[len(targets) :]:
        fig.delaxes(ax)
    fig.tight_layout()
    return fig


def plot_source_curves(evals: pd.DataFrame) -> Figure:
    """Figure with one panel per task of the source runs: each source run's evaluation return against
    environment steps (all its tasks together), labelled with its folder's name."""
    import matplotlib.pyplot as plt

    sources = evals[evals["kind"] == "source"]
    if sources.empty:
        raise ConfigError("evals holds no source runs to plot")
    tasks = list(dict.fromkeys(sources.sort_values("task")["task"]))
    fig, axes = plt.subplots(
        1, len(tasks), figsize=(max(CURVES_WIDTH, PANEL_WIDTH * len(tasks)), PANEL_HEIGHT), squeeze=False
    )
    for ax, task in zip(axes.flat, tasks):
        for run, curve in sources[sources["task"] == task].groupby("run", sort=True):
            ax.plot(curve["step"], curve["return"], label=Path(run).name)  # the folder's name, not the machine's path
        _label_panel(ax, task, "environment steps (all the source's tasks)")
    fig.tight_layout()
    return fig


def plot_policy_evaluation(curves: pd.DataFrame, final: pd.DataFrame) -> Figure:
    """Figure with one panel per task: each run's evaluation curve, its final policy and a random policy.

    curves: eval.csv rows with a `run` column (run, task, step, return); final: the rows of
    ftlkit.training.experiment.evaluate_run with a `run` column (run, task, policy, episode, return).
    The final policy is drawn as mean ± 1 std right of the curve's end, the random policy as a
    mean ± 1 std band.
    """
    import matplotlib.pyplot as plt

    missing = {"run", "task", "step", "return"} - set(curves.columns) | (
        {"run", "task", "policy", "return"} - set(final.columns)
    )
    if missing:
        raise ConfigError(f"curves and final need the columns {sorted(missing)}")
    tasks = ordered_targets(final["task"])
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
            ax.errorbar(
                [end * (1.03 + 0.03 * k)],
                [ours.mean()],
                [ours.std()],
                fmt="s",
                color=color,
                capsize=3,
                label=f"final policy ({len(ours)} episodes, ±1 std)" if k == 0 else None,
            )
        rand = final[(final["task"] == task) & (final["policy"] == "random")]["return"]
        ax.axhline(rand.mean(), color="red", label=f"random policy ({rand.mean():.0f} ± {rand.std():.0f})")
        ax.axhspan(rand.mean() - rand.std(), rand.mean() + rand.std(), color="red", alpha=0.2, linewidth=0)
        _label_panel(ax, task, legend="x-small")
    fig.tight_layout()
    return fig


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
        ax.fill_between(
            curve["tau"], curve["fraction_low"], curve["fraction_high"], color=color, alpha=0.2, linewidth=0
        )
    ax.set_xlabel("final return against the baseline's mean b: 1 + (final - b) / |b| (τ)")
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def plot_omega_sweep(numeric: pd.DataFrame, paper: pd.DataFrame | None = None) -> Figure:
    """A metric against omega (omega_table_numeric of one target): per source count the across-seed
    mean with ±1 std error bars; the baseline as a horizontal line with a ±1 std band. Given `paper`
    (comparison.paper_sweep: the target's Table 3, or the omegas 0.0 and 0.2 of the paper's main
    tables), a second panel beside it draws the paper's numbers for the same source counts, so that
    the two shapes read side by side."""
    import matplotlib.pyplot as plt

    if numeric["target"].nunique() != 1:
        raise ConfigError("numeric must hold one target (omega_table_numeric)")
    target, metric = numeric["target"].iloc[0], numeric["metric"].iloc[0]
    title = f"{TASK_TITLES.get(target, target)}: {metric} return against ω"
    if paper is None:
        fig, ax = plt.subplots(figsize=(5, 3.2))
        _draw_sweep(ax, numeric, title)
    else:
        columns = set(numeric["column"])
        paper = paper[(paper["target"] == target) & paper["column"].isin(columns)]
        if paper.empty:
            raise ConfigError(f"paper holds no row of target {target!r} for the columns {sorted(columns)}")
        fig, (ax, ax_paper) = plt.subplots(1, 2, figsize=(10, 3.2))
        _draw_sweep(ax, numeric, f"{title}, ours")
        kinds = ["baseline" if column == "Baseline" else "transfer" for column in paper["column"]]
        source = "Table 3" if paper["table"].str.startswith("sweep_").all() else "tables at ω 0.0 and 0.2"
        _draw_sweep(ax_paper, paper.assign(kind=kinds), f"the paper's {source} ({metric}, 1e6 steps)")
    fig.tight_layout()
    return fig


def _draw_sweep(ax, rows: pd.DataFrame, title: str) -> None:
    """Per source count, mean ± std against omega; the baseline as a line with its ±1 std band."""
    for column, group in rows[rows["kind"] == "transfer"].groupby("column", sort=True):
        group = group.sort_values("omega")
        ax.errorbar(group["omega"], group["mean"], yerr=group["std"], marker="o", capsize=3, label=column)
    for _, row in rows[rows["kind"] == "baseline"].iterrows():
        ax.axhline(row["mean"], color="tab:green", label="Baseline")
        if not pd.isna(row["std"]):
            ax.axhspan(row["mean"] - row["std"], row["mean"] + row["std"], color="tab:green", alpha=0.15, linewidth=0)
    ax.set_title(title, fontsize="medium")
    omegas = sorted(set(rows.loc[rows["kind"] == "transfer", "omega"].astype(float)))
    ax.set_xticks(omegas, [omega_label(o) for o in omegas])  # the omegas drawn, as the paper writes them
    ax.set_xlabel("ω")
    ax.set_ylabel("episode return")
    ax.legend(fontsize="small")
