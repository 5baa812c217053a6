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
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ftlkit.errors import ConfigError
from ftlkit.paths import project_path

TASK, PROFILE = "invertedpendulum", "cpu"
# The factors and their levels; the first level of each is the cpu profile's (Dreamer v1's) value.
FACTORS = {"init": ("keras", "torch"), "adam_eps": (1e-7, 1e-4), "train_steps": (50, 100)}
DEFAULT_CELL = {factor: levels[0] for factor, levels in FACTORS.items()}
ALL_CELLS = [dict(zip(FACTORS, levels)) for levels in itertools.product(*FACTORS.values())]
# The stage `long` compares the most promising faithful cell (Dreamer v1's init and epsilon; the
# collapse stage's read-out picks its replay ratio) with the defaults.
FAITHFUL_CELL = {**DEFAULT_CELL, "train_steps": 100}
# A run's actor has collapsed when, in its last training round, nearly all its actions at the
# batch's real states are saturated (policy_saturated; the initial actor's std of 5 saturates
# about 60%) and its collected episode acts on one side (|episode_action|; a symmetric policy
# gives about 0, a policy pinned at +-1 under the exploration noise of 0.3 about 0.88): the
# constant push against one end of the rail.
COLLAPSE_SATURATED, COLLAPSE_ACTION = 0.9, 0.75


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


def train_command(cell: dict, seed: int, steps: int, out: Path) -> list[str]:
    """The command line of one run: the cpu profile, one thread, the cell's factors."""
    sets = {**cell, "steps": steps, "threads": 1}
    return [sys.executable, "-m", "ftlkit", "train", "--params", PROFILE, "--tasks", TASK, "--seed", str(seed),
            "--out", str(out), "--no-progress", *itertools.chain.from_iterable(
                ("--set", f"{key}={value}") for key, value in sets.items())]


def run_stage(stage_name: str, workers: int = 2, out: str | Path = OUT, results: str | Path = RESULTS,
              on_published=None) -> dict[str, str]:
    """Train every run of the stage not yet published, `workers` at a time, publishing each as it
    completes (on_published(path) then, e.g. to commit it). Returns each run's status."""
    from ftlkit.publish import is_published, publish_run

    s = stage(stage_name)
    if workers < 1:
        raise ConfigError(f"workers: must be a positive integer; got {workers}")
    out, results = project_path(out) / stage_name, project_path(results) / stage_name
    status = {name: "skipped" for name, _, _ in planned_runs(stage_name) if is_published(results / name)}
    pending = [(n, c, seed) for n, c, seed in planned_runs(stage_name) if n not in status]

    def one(name: str, cell: dict, seed: int) -> None:
        folder = out / name
        folder.mkdir(parents=True, exist_ok=True)
        with open(folder / "log.txt", "a") as log:
            code = subprocess.run(train_command(cell, seed, s.steps, folder), stdout=log, stderr=subprocess.STDOUT).returncode
        if code != 0:
            status[name] = "failed"
            print(f"FAILED {name} (exit {code}; {folder / 'log.txt'})", flush=True)
            return
        dest = publish_run(folder, results / name)
        status[name] = "done"
        print(f"done {name}", flush=True)
        if on_published is not None:
            on_published(dest)

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda run: one(*run), pending))
    return status


def summary(stage_name: str, results: str | Path = RESULTS):
    """One row per cell of the published runs: seeds, collapsed seeds, the policy's statistics in
    the last training round and the evaluation returns at 5e3 steps and at the end."""
    import pandas as pd

    s = stage(stage_name)
    folder = project_path(results) / stage_name
    rows = []
    for name, cell, seed in planned_runs(stage_name):
        run = folder / name
        if not (run / "done").exists():
            continue
        train, evals = pd.read_csv(run / "train.csv"), pd.read_csv(run / "eval.csv")
        last = train.iloc[-1]
        at = lambda step: float(evals.loc[evals.step == step, "return"].mean())  # noqa: E731
        rows.append({"cell": cell_name(cell), **cell, "seed": seed,
                     "collapsed": bool(last.policy_saturated > COLLAPSE_SATURATED
                                       and abs(last.episode_action) > COLLAPSE_ACTION),
                     "actor_grad_norm": last.actor_grad_norm, "policy_mean_abs": last.policy_mean_abs,
                     "policy_std": last.policy_std, "policy_saturated": last.policy_saturated,
                     "episode_action": last.episode_action, "return_5000": at(5000),
                     "return_final": at(s.steps), "best": float(evals["return"].max())})
    runs = pd.DataFrame(rows)
    if runs.empty:
        raise ConfigError(f"stage: no complete run of stage {stage_name!r} in {folder}")
    cells = runs.groupby("cell", sort=False).agg(
        seeds=("seed", "count"), collapsed=("collapsed", "sum"), actor_grad_norm=("actor_grad_norm", "median"),
        policy_saturated=("policy_saturated", "mean"), return_5000=("return_5000", "mean"),
        return_5000_sd=("return_5000", "std"), return_final=("return_final", "mean"), best=("best", "max"))
    return runs, cells


def add_arguments(p) -> None:
    """The options of `python -m ftlkit plateau`."""
    p.add_argument("action", choices=("run", "summary"), help="run: train and publish the stage's runs; "
                                                                "summary: its table (cells.csv, runs.csv)")
    p.add_argument("--stage", required=True, choices=tuple(STAGES))
    p.add_argument("--workers", type=int, default=2, help="runs at a time, one thread each (run)")
    p.add_argument("--out", default=str(OUT), help="where the runs train")
    p.add_argument("--results", default=str(RESULTS), help="where they are published")


def command(args) -> int:
    """`python -m ftlkit plateau run|summary --stage S`."""
    if args.action == "run":
        status = run_stage(args.stage, args.workers, args.out, args.results)
        print("plateau: " + ", ".join(f"{sum(v == k for v in status.values())} {k}" for k in ("done", "skipped", "failed")))
        return 1 if "failed" in status.values() else 0
    runs, cells = summary(args.stage, args.results)
    folder = project_path(args.results) / args.stage
    runs.to_csv(folder / "runs.csv", index=False)
    cells.round(4).to_csv(folder / "cells.csv")
    print(cells.round(3).to_string())
    return 0
