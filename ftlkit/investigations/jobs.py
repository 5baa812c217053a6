"""A set of independent command-line runs, a few at a time, each published as it completes: the
runner of the evidence experiments (ftlkit.investigations.plateau, ftlkit.investigations.evidence). A study with
dependencies,
notebooks and Ray is ftlkit.study's job.

Each job is one or more commands run in turn into the job's folder (their output appended to its
log.txt); a job whose commands all succeed is published (ftlkit.study.publish.publish_run) into the
results folder under the same name. A job already published there is skipped.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from ftlkit.errors import ConfigError
from ftlkit.training.run_files import LOG_FILE, RunStatus, tally


@dataclass(frozen=True)
class Job:
    name: str  # the run folder's name, in the output and the results folder
    commands: tuple[tuple[str, ...], ...]  # run in turn; each gets the folder as its last argument


def train_command(profile: str, task: str, seed: int, sets: dict) -> tuple[str, ...]:
    """`python -m ftlkit train` of one from-scratch run on one thread, its folder to follow (run_jobs adds it):
    the profile, the task, the seed and each config key of `sets` as `--set KEY=VALUE`."""
    keys = {**sets, "threads": 1}
    return (
        sys.executable,
        "-m",
        "ftlkit",
        "train",
        "--params",
        profile,
        "--tasks",
        task,
        "--seed",
        str(seed),
        "--no-progress",
        *itertools.chain.from_iterable(("--set", f"{k}={v}") for k, v in keys.items()),
        "--out",
    )


def run_jobs(
    jobs: list[Job], out: Path, results: Path, workers: int, on_published: Callable[[Path], None] | None = None
) -> dict[str, RunStatus]:
    """Run the jobs not yet published, `workers` at a time; each job's status: skipped, done or failed."""
    from ftlkit.study.publish import is_published, publish_run

    if workers < 1:
        raise ConfigError(f"workers: must be a positive integer; got {workers}")
    status = {job.name: RunStatus.SKIPPED for job in jobs if is_published(results / job.name)}

    def run(job: Job) -> None:
        folder = out / job.name
        folder.mkdir(parents=True, exist_ok=True)
        for command in job.commands:
            with open(folder / LOG_FILE, "a") as log:
                code = subprocess.run([*command, str(folder)], stdout=log, stderr=subprocess.STDOUT).returncode
            if code != 0:
                status[job.name] = RunStatus.FAILED
                print(f"FAILED {job.name} (exit {code}; {folder / LOG_FILE})", flush=True)
                return
        dest = publish_run(folder, results / job.name)
        status[job.name] = RunStatus.DONE
        print(f"done {job.name}", flush=True)
        if on_published is not None:
            on_published(dest)

    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(run, [job for job in jobs if job.name not in status]))
    return status


def status_line(what: str, status: dict[str, RunStatus]) -> str:
    """e.g. 'plateau: 3 done, 37 skipped, 0 failed'."""
    return f"{what}: " + ", ".join(f"{n} {k}" for k, n in tally(status).items())
