"""The pendulum plateau factorial: which of Dreamer v1's initialisation, Adam's epsilon and the
replay ratio keeps a cpu-profile baseline pushing against the rail (docs/evidence.md).

Every cell is a from-scratch run of the pixel swing-up pendulum with the `cpu` profile, changed
only in the factors below. A stage is a set of cells, a budget and seeds:

    collapse   all 8 cells, 6,000 environment steps: has the actor collapsed by then?
    long       the most promising faithful cell beside the current defaults, to 5e4 steps

    python -m ftlkit plateau run --stage collapse --workers 2     # resumable; publishes each run
    python -m ftlkit plateau summary --stage collapse             # the table and the figure

Runs train into outputs/plateau/<stage>/<run> and are published (their light files) into
results/plateau/<stage>/<run> as each completes; a run published there is not run again.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

from ftlkit.errors import ConfigError
from ftlkit.investigations import evidence
from ftlkit.investigations.jobs import Job, run_jobs, status_line, train_command
from ftlkit.paths import project_path
from ftlkit.training.run_files import EVAL_FILE, TRAIN_FILE, RunStatus, is_complete

TASK, PROFILE = "invertedpendulum", "cpu"
# The factors and their levels; the first level of each is the cpu profile's (Dreamer v1's) value.
FACTORS = {"init": ("keras", "torch"), "adam_eps": (1e-7, 1e-4), "train_steps": (50, 100)}
DEFAULT_CELL = {factor: levels[0] for factor, levels in FACTORS.items()}
ALL_CELLS = [dict(zip(FACTORS, levels)) for levels in itertools.product(*FACTORS.values())]
# The stage `long` compares the most promising faithful cell (Dreamer v1's init and epsilon; the
# collapse stage's read-out picks its replay ratio) with the defaults.
FAITHFUL_CELL = {**DEFAULT_CELL, "train_steps": 100}
# A run has collapsed onto the plateau when every episode it collects from COLLAPSE_FROM steps on
# acts on one side, against one end of the rail or the other (|episode_action| above
# COLLAPSE_ACTION: a symmetric policy gives about 0, one pinned at +-1 under the exploration noise
# of 0.3 about 0.88). The policy statistics (policy_saturated, policy_std, actor_grad_norm) show
# the same as it happens; the initial actor's std of 5 alone saturates about 60% of its actions.
COLLAPSE_FROM, COLLAPSE_ACTION = 3000, 0.75


@dataclass(frozen=True)
class Stage:
    steps: int
    seeds: tuple[int, ...]
    cells: tuple[tuple[tuple[str, object], ...], ...]


def _cells(*cells: dict) -> tuple:
    return tuple(tuple(cell.items()) for cell in cells)


STAGES = {
    "collapse": Stage(6000, (0, 1, 2, 3, 4), _cells(*ALL_CELLS)),
    "long": Stage(50_000, (0, 1, 2, 3, 4), _cells(DEFAULT_CELL, FAITHFUL_CELL)),
}
OUT, RESULTS = Path("outputs/plateau"), Path("results/plateau")
SUMMARY_FILES = ("runs.csv", "cells.csv", "curves.png")  # a stage's summary, in results/plateau/<stage>/
CURVES_DPI = 70


def cell_name(cell: dict) -> str:
    """e.g. keras_eps1e-07_ts50."""
    return f"{cell['init']}_eps{cell['adam_eps']:.0e}_ts{cell['train_steps']}"


def run_name(cell: dict, seed: int) -> str:
    return f"{cell_name(cell)}_s{seed}"


def stage(name: str) -> Stage:
    if name not in STAGES:
        raise ConfigError(f"stage: unknown stage {name!r}; allowed: {', '.join(STAGES)}")
    return STAGES[name]


def planned_runs(stage_name: str) -> list[tuple[str, dict, int]]:
    """(run name, cell, seed) of a stage, seed by seed: a stage stopped part way has whole seeds of every cell."""
    s = stage(stage_name)
    return [(run_name(dict(cell), seed), dict(cell), seed) for seed in s.seeds for cell in s.cells]


def run_stage(
    stage_name: str, workers: int = 2, out: str | Path = OUT, results: str | Path = RESULTS, on_published=None
) -> dict[str, RunStatus]:
    """Train every run of the stage not yet published, `workers` at a time, publishing each as it
    completes (on_published(path) then). Returns each run's status (ftlkit.investigations.jobs.run_jobs)."""
    steps = stage(stage_name).steps
    jobs = [
        Job(name, (train_command(PROFILE, TASK, seed, {**cell, "steps": steps}),))
        for name, cell, seed in planned_runs(stage_name)
    ]
    return run_jobs(jobs, project_path(out) / stage_name, project_path(results) / stage_name, workers, on_published)


def collapsed(train) -> bool:
    """Whether every episode collected from COLLAPSE_FROM steps on pushes against one end (train.csv's rows)."""
    late = train[train.step >= COLLAPSE_FROM]
    return bool(len(late) and (late.episode_action.abs() > COLLAPSE_ACTION).all())


def summary(stage_name: str, results: str | Path = RESULTS, learning_check: str | Path = evidence.RESULTS):
    """One row per cell of the published runs: seeds, collapsed seeds (`collapsed`), the policy's
    statistics in the last training round, the evaluation returns at 5e3 steps and at the end, and
    the seeds that learned: a final evaluation at or above the published learning check's threshold
    for the pendulum (ftlkit.investigations.evidence; `learned_at`: a run's first evaluation step there)."""
    import pandas as pd

    s = stage(stage_name)
    folder = project_path(results) / stage_name
    least = evidence.published_threshold(TASK, learning_check)
    rows = []
    for name, cell, seed in planned_runs(stage_name):
        run = folder / name
        if not is_complete(run):
            continue
        train, evals = pd.read_csv(run / TRAIN_FILE), pd.read_csv(run / EVAL_FILE)
        last = train.iloc[-1]
        curve = evals.groupby("step")["return"].mean()
        final = float(curve.get(s.steps, float("nan")))
        above = curve.index[curve >= least]
        rows.append(
            {
                "cell": cell_name(cell),
                **cell,
                "seed": seed,
                "collapsed": collapsed(train),
                "actor_grad_norm": last.actor_grad_norm,
                "policy_mean_abs": last.policy_mean_abs,
                "policy_std": last.policy_std,
                "policy_saturated": last.policy_saturated,
                "episode_action": last.episode_action,
                "return_5000": float(curve.get(5000, float("nan"))),
                "return_final": final,
                "best": float(curve.max()),
                "threshold": least,
                "learned": bool(final >= least),
                "learned_at": int(above[0]) if len(above) else None,
            }
        )
    runs = pd.DataFrame(rows)
    if runs.empty:
        raise ConfigError(f"stage: no complete run of stage {stage_name!r} in {folder}")
    runs["learned_at"] = runs.learned_at.astype("Int64")
    cells = runs.groupby("cell", sort=False).agg(
        seeds=("seed", "count"),
        collapsed=("collapsed", "sum"),
        actor_grad_norm=("actor_grad_norm", "median"),
        policy_saturated=("policy_saturated", "mean"),
        return_5000=("return_5000", "mean"),
        return_5000_sd=("return_5000", "std"),
        return_final=("return_final", "mean"),
        best=("best", "max"),
        learned=("learned", "sum"),
    )
    return runs, cells


CURVES = ("episode_action", "policy_saturated", "policy_mean_abs", "actor_grad_norm")  # train.csv, by round


def plot(stage_name: str, results: str | Path = RESULTS, threshold: float | None = None):
    """Per cell, the seeds' policy statistics by training round (CURVES) and their evaluation
    returns (with the threshold of `learned`, if given): one column per cell, one row per quantity."""
    import matplotlib.pyplot as plt
    import pandas as pd

    folder = project_path(results) / stage_name
    cells = [dict(cell) for cell in stage(stage_name).cells]
    fig, axes = plt.subplots(
        len(CURVES) + 1,
        len(cells),
        figsize=(2.6 * len(cells), 1.9 * (len(CURVES) + 1)),
        sharex=True,
        sharey="row",
        squeeze=False,
    )
    for column, cell in enumerate(cells):
        axes[0, column].set_title(cell_name(cell), fontsize=8)
        for seed in stage(stage_name).seeds:
            run = folder / run_name(cell, seed)
            if not is_complete(run):
                continue
            train, evals = pd.read_csv(run / TRAIN_FILE), pd.read_csv(run / EVAL_FILE)
            for row, curve in enumerate(CURVES):
                axes[row, column].plot(train.step, train[curve], lw=0.9)
            mean = evals.groupby("step")["return"].mean()
            axes[-1, column].plot(mean.index, mean.values, marker=".", lw=0.9)
        if threshold is not None:
            axes[-1, column].axhline(threshold, color="grey", ls="--", lw=0.8)
    for row, label in enumerate([*CURVES, "eval return"]):
        axes[row, 0].set_ylabel(label, fontsize=8)
    axes[CURVES.index("actor_grad_norm"), 0].set_yscale("log")
    for ax in axes[-1]:
        ax.set_xlabel("environment step", fontsize=8)
    for ax in axes.flat:
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    return fig


def write_summary(stage_name: str, results: str | Path, learning_check: str | Path, folder: str | Path):
    """A stage's summary of its runs published in results, written to folder as SUMMARY_FILES: runs.csv,
    cells.csv (to 4 decimals) and the plot (at CURVES_DPI); (runs, cells)."""
    import matplotlib.pyplot as plt

    folder = Path(folder)
    runs, cells = summary(stage_name, results, learning_check)
    runs_file, cells_file, figure_file = SUMMARY_FILES
    runs.to_csv(folder / runs_file, index=False)
    cells.round(4).to_csv(folder / cells_file)
    fig = plot(stage_name, results, runs.threshold.iloc[0])
    fig.savefig(folder / figure_file, dpi=CURVES_DPI)
    plt.close(fig)
    return runs, cells


def add_arguments(p) -> None:
    """The options of `python -m ftlkit plateau`."""
    p.add_argument(
        "action",
        choices=("run", "summary"),
        help=f"run: train and publish the stage's runs; summary: its tables and figure ({', '.join(SUMMARY_FILES)})",
    )
    p.add_argument("--stage", required=True, choices=tuple(STAGES))
    p.add_argument("--workers", type=int, default=2, help="runs at a time, one thread each (run)")
    p.add_argument("--out", default=str(OUT), help="where the runs train")
    p.add_argument("--results", default=str(RESULTS), help="where they are published")
    p.add_argument(
        "--learning-check",
        default=str(evidence.RESULTS),
        help="the published learning check whose pendulum threshold counts a run as learned (summary)",
    )


def command(args) -> int:
    """`python -m ftlkit plateau run|summary --stage S`."""
    if args.action == "run":
        status = run_stage(args.stage, args.workers, args.out, args.results)
        print(status_line("plateau", status))
        return 1 if RunStatus.FAILED in status.values() else 0
    folder = project_path(args.results) / args.stage
    runs, cells = write_summary(args.stage, args.results, args.learning_check, folder)
    print(cells.round(3).to_string())
    print(f"learned: final evaluation at or above {runs.threshold.iloc[0]:.0f} (the learning check's threshold)")
    print(f"figure: {folder / SUMMARY_FILES[-1]}")
    return 0
