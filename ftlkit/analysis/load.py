"""Loading a study: its run folders below a root (ftlkit.training.run_files), one row per run and per evaluation.

A published run (one with a manifest, ftlkit.study.publish) is read only if its files match its manifest;
in a published study every complete run must have one. An eval.csv that is not whole (cut short,
a row of the wrong length, a value that is not a number), that repeats a (step, task, episode), whose
steps go backwards for a task, or whose evaluations do not follow its params.yaml's schedule (check_schedule) is
refused by name and line, never read as a number.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path

import pandas as pd

from ftlkit.errors import ConfigError, CorruptFileError
from ftlkit.training.run_files import (
    EVAL_COLUMNS,
    EVAL_FILE,
    MANIFEST_FILE,
    PARAMS_FILE,
    check_manifest,
    has_manifest,
    is_complete,
    read_params,
)

KINDS = ("source", "baseline", "transfer")
RUN_COLUMNS = [
    "run",
    "kind",
    "target",
    "tasks",
    "n_sources",
    "source_tasks",
    "omega",
    "omega_dynamics",
    "plan",
    "seed",
    "steps",
    "profile",
    "source",
    "eval_every",
]


def _run_folders(root: Path, complete_only: bool) -> list[Path]:
    """Folders below root with params.yaml next to eval.csv (and a done marker if complete_only)."""
    if not root.is_dir():
        raise ConfigError(f"root {str(root)!r} is not a directory")
    folders = sorted(p.parent for p in root.rglob(PARAMS_FILE) if (p.parent / EVAL_FILE).is_file())
    check_published(folders)
    return [f for f in folders if not complete_only or is_complete(f)]


def check_published(folders: list[Path]) -> None:
    """Refuse (CorruptFileError naming the file) a published run whose files differ from its manifest
    and, where some runs have a manifest (a published study), a complete one without (an interrupted
    publish)."""
    published = [f for f in folders if has_manifest(f)]
    for folder in published:
        check_manifest(folder)
    unsealed = [f for f in folders if published and is_complete(f) and not has_manifest(f)]
    if unsealed:
        raise CorruptFileError(
            f"{unsealed[0] / MANIFEST_FILE}: missing, in a published study: the run was not "
            f"published whole; publish it again from the study folder that ran it (python -m "
            f"ftlkit publish --study STUDY --to {unsealed[0].parent}, STUDY apart from it)"
        )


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


def read_eval_csv(path: Path) -> pd.DataFrame:
    """An eval.csv, whole: every row ends with a line break and has the header's fields, step, episode,
    return and length are finite numbers; otherwise a CorruptFileError that names the file and line."""
    text = path.read_text()
    if text and not text.endswith("\n"):
        raise CorruptFileError(f"{path}: its last line has no line break: the file was cut short")
    rows = list(csv.reader(io.StringIO(text)))
    header = rows[0] if rows else []
    missing = sorted(set(EVAL_COLUMNS) - set(header))
    if missing:
        raise ConfigError(f"{path}: missing columns {missing}")
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise CorruptFileError(f"{path}, line {line}: {len(row)} fields where the header has {len(header)}")
        for column in ("step", "episode", "return", "length"):
            value = row[header.index(column)]
            if not _is_finite_number(value):
                raise CorruptFileError(f"{path}, line {line}: {column} {value!r} is not a finite number")
    _check_order(path, header, rows[1:])
    return pd.read_csv(io.StringIO(text))


def _check_order(path: Path, header: list[str], rows: list[list[str]]) -> None:
    """Refuse (CorruptFileError naming the file and line) a row that repeats an earlier row's (step, task,
    episode), or whose step is below that of the task's row before it."""
    step, task, episode = (header.index(c) for c in ("step", "task", "episode"))
    seen: dict[tuple, int] = {}
    last: dict[str, str] = {}  # task -> the step of its latest row
    for line, row in enumerate(rows, start=2):
        key = (float(row[step]), row[task], float(row[episode]))
        if key in seen:
            raise CorruptFileError(
                f"{path}, line {line}: step {row[step]}, task {row[task]}, episode {row[episode]} "
                f"repeats line {seen[key]}: a duplicated evaluation row"
            )
        if row[task] in last and key[0] < float(last[row[task]]):
            raise CorruptFileError(
                f"{path}, line {line}: step {row[step]} of {row[task]} after its step "
                f"{last[row[task]]}: the evaluation steps go backwards"
            )
        seen[key], last[row[task]] = line, row[step]


def check_schedule(episodes: pd.DataFrame, params: dict, path: Path, complete: bool) -> None:
    """Refuse (CorruptFileError naming the file) evaluations that ftlkit.training.train's schedule of these params
    cannot have made: it evaluates at step 0, then at the end of the first round past each eval_every
    boundary (a later interval each time) and once the budget `steps` is reached, then stops; each time
    eval_episodes episodes of every task. A complete run's last evaluation reaches its budget. Params
    without eval_every (runs made elsewhere) are not checked."""
    every, budget = params.get("eval_every"), params.get("steps")
    if not every or not budget or episodes.empty:
        return
    steps = sorted(episodes["step"].unique())
    for before, step in zip(steps, steps[1:]):
        if before >= budget:
            raise CorruptFileError(
                f"{path}: an evaluation at step {step:g} after the one at {before:g}, which "
                f"reached the budget of its params.yaml (steps {budget})"
            )
        if step // every <= before // every and step < budget:
            raise CorruptFileError(
                f"{path}: evaluations at steps {before:g} and {step:g}, in one interval of "
                f"its params.yaml's eval_every ({every}): not its schedule"
            )
    if complete and steps[-1] < budget:
        raise CorruptFileError(
            f"{path}: the run is complete but its last evaluation is at step {steps[-1]:g}, "
            f"before the budget of its params.yaml (steps {budget})"
        )
    expected = params.get("eval_episodes")
    counts = episodes.groupby(["step", "task"])["episode"].nunique()
    for task in params.get("tasks") or []:
        for step in steps:
            found = counts.get((step, task), 0)
            if expected is not None and found != expected or expected is None and found == 0:
                raise CorruptFileError(
                    f"{path}: step {step:g}: {found} evaluation episode(s) of {task}, where its "
                    f"params.yaml asks {expected if expected is not None else 'at least 1'}"
                )


def _is_finite_number(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _read_evals(folder: Path) -> pd.DataFrame:
    """A run's eval.csv, checked against its params' schedule, averaged over evaluation episodes: one row per
    (task, step)."""
    episodes = read_eval_csv(folder / EVAL_FILE)
    check_schedule(episodes, read_params(folder), folder / EVAL_FILE, is_complete(folder))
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


def check_evals(evals: pd.DataFrame) -> None:
    """Raise if evals lacks the columns that load_evals writes."""
    missing = sorted(set(RUN_COLUMNS + ["task", "step", "return"]) - set(evals.columns))
    if missing:
        raise ConfigError(f"evals is missing columns {missing}; build it with load_evals")
