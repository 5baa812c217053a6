"""Executing one run: its notebook through papermill into its folder, the report rendered to HTML."""

from __future__ import annotations

import ctypes
import functools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from ftlkit.errors import ConfigError, CorruptFileError, DiskFullError, RunLockedError
from ftlkit.locks import exclusive_lock
from ftlkit.paths import REPO
from ftlkit.study import publish
from ftlkit.study.gate import gate_failure
from ftlkit.study.spec import PATH_PARAMETERS, RunSpec
from ftlkit.training import run_files
from ftlkit.training.run_files import RunStatus, tally

KERNEL = "python3"  # the kernelspec of the interpreter that runs papermill (the venv's)
PR_SET_PDEATHSIG = 1  # prctl(2): the signal a process gets when its parent dies (Linux)
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform == "linux" else None  # loaded before any fork


def is_up_to_date(run: RunSpec, root: Path, runs: Mapping[str, RunSpec]) -> bool:
    """A study entry needs no work: a run's done marker exists; the report's report.html is newer than every
    dependency's marker."""
    if run.kind != "report":
        return run_files.is_complete(root / run.out)
    html = root / "report.html"
    markers = [root / runs[d].out / run_files.DONE_FILE for d in run.depends_on]
    return html.exists() and all(m.exists() and m.stat().st_mtime <= html.stat().st_mtime for m in markers)


def notebook_arguments(run: RunSpec, root: Path) -> dict[str, Any]:
    """The run's notebook parameters, its paths (relative to the study folder) made absolute below root."""
    root = Path(root).resolve()
    return {name: str(root / value) if name in PATH_PARAMETERS else value for name, value in run.parameters.items()}


def papermill_command(run: RunSpec, root: Path) -> list[str]:
    """papermill (its kernel on Unix sockets: ftlkit.study.papermill_engine) executing the run's notebook into its
    folder,
    the study folder as cwd."""
    return [
        sys.executable,
        "-m",
        "ftlkit.study.papermill_engine",
        str(REPO / run.notebook),
        str(root / run.executed),
        "-y",
        yaml.safe_dump(notebook_arguments(run, root)),
        "--cwd",
        str(root),
        "-k",
        KERNEL,
        "--log-output",
        "--no-progress-bar",
    ]


def _die_with_parent(parent: int) -> None:
    """In papermill's process before it starts (Linux): SIGKILL when the study dies, even by SIGKILL; its
    kernel follows (ipykernel exits when its parent does). A parent already gone: exit at once."""
    if _LIBC is not None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


def render_html(executed: Path) -> Path:
    """The executed notebook as HTML next to it: code cells and their In/Out prompts hidden, figures and
    videos embedded (one self-contained file)."""
    from nbconvert import HTMLExporter

    exporter = HTMLExporter(exclude_input=True, exclude_input_prompt=True, exclude_output_prompt=True)
    body, _ = exporter.from_filename(str(executed))
    html = executed.with_suffix(".html")
    html.write_text(body, encoding="utf-8")
    return html


def execute_run(run: RunSpec, root: Path, retries: int = 1) -> bool:
    """Execute one run (1 + retries attempts), appending to its log; the report is rendered to HTML.

    The executed notebook's lock is held meanwhile: a run that another process (a second study, or
    a Ray retry while the first attempt still runs) executes already fails at once, untouched; a run
    that another process completed meanwhile is not executed again (its notebook is kept). Its lock
    file is removed once the attempts end: the run folder's own lock guards its files."""
    lock = root / f"{run.executed}.lock"
    try:
        with exclusive_lock(lock, f"{run.name}: its notebook {root / run.executed}", remove=True):
            return _attempts(run, root, retries)
    except RunLockedError as err:
        tqdm.write(str(err))
        return False


def _attempts(run: RunSpec, root: Path, retries: int) -> bool:
    """execute_run's attempts, with the notebook's lock held."""
    if run.kind != "report" and run_files.is_complete(root / run.out):
        return True
    (root / run.out).mkdir(parents=True, exist_ok=True)
    log = root / run.log
    for attempt in range(1, retries + 2):
        with open(log, "a") as f:
            f.write(f"== {run.name}: attempt {attempt} of {retries + 1}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            f.flush()
            ok = (
                subprocess.run(
                    papermill_command(run, root),
                    stdout=f,
                    stderr=subprocess.STDOUT,
                    preexec_fn=functools.partial(_die_with_parent, os.getpid()),
                ).returncode
                == 0
            )
            if ok and run.kind == "report":
                try:
                    publish.portable_notebook(root / run.executed)
                    render_html(root / run.executed)
                except Exception as err:  # noqa: BLE001 - any rendering failure fails the attempt, logged
                    f.write(f"rendering {run.executed} to HTML failed: {err!r}\n")
                    ok = False
        if ok:
            return True
    return False


def _tail(path: Path, lines: int = 15) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""


class Progress:
    """Each run's outcome: a progress bar over the runs and a line per run that ran, failed or is blocked."""

    def __init__(self, order: list[RunSpec], root: Path, retries: int, report_root: Path | None = None):
        self.root, self.retries = root, retries
        self.status: dict[str, RunStatus] = {}
        self.report_root = report_root or root  # where the report is executed: the results folder, if any
        self.bar = tqdm(total=len(order), unit="run", desc="study")
        self.hours: dict[str, float | None] = {}  # each run's estimated run-hours (estimates.run_hours)
        self.on_done: Callable[[RunSpec], Any] | None = None  # called for each run that completes (publish)
        self.fault: Exception | None = None  # the first fault of on_done: no run starts after it
        self.gated: dict[str, str] = {}  # the sources that failed their gate: why
        self.gates = {r.name for r in order if r.gate is not None}  # the sources with a gate

    def finish(self, run: RunSpec, outcome: RunStatus, error: str = "") -> None:
        if outcome == RunStatus.DONE and run.kind != "report" and self.on_done is not None and self.fault is None:
            try:
                self.on_done(run)
            except (ConfigError, CorruptFileError, DiskFullError) as err:
                self.fault = err
        self.status[run.name] = outcome
        if run.gate is not None and outcome in (RunStatus.DONE, RunStatus.SKIPPED):
            self._check_gate(run)
        self.bar.update(1)
        self.bar.set_postfix({**tally(self.status), **self.hours_done_and_left()})
        root = self.report_root if run.kind == "report" else self.root
        if outcome == RunStatus.FAILED:
            tqdm.write(
                f"FAILED {run.name} after {self.retries + 1} attempt(s): folder {root / run.out}, "
                f"log {root / run.log}\n{error or _tail(root / run.log)}"
            )
        elif outcome == RunStatus.BLOCKED:
            failed = [d for d in run.depends_on if self.status.get(d) in (RunStatus.FAILED, RunStatus.BLOCKED)]
            reasons = [self.gated[d] for d in run.depends_on if d in self.gated]
            if failed:
                reasons.insert(0, f"it depends on {', '.join(failed)}")
            tqdm.write(f"BLOCKED {run.name}: {'; '.join(reasons)}")
        elif outcome == RunStatus.DONE:
            tqdm.write(f"done {run.name}")

    def hours_done_and_left(self) -> dict[str, str]:
        """The bar's run-hours: those of the runs done or skipped, and of the runs still to run (the plan's
        estimates; nothing where a run has none)."""
        known = {name: h for name, h in self.hours.items() if h is not None}
        if not self.hours or len(known) < len(self.hours):
            return {}
        finished = (RunStatus.DONE, RunStatus.SKIPPED)
        done = sum(h for name, h in known.items() if self.status.get(name) in finished)
        left = sum(h for name, h in known.items() if name not in self.status)
        return {"run-hours": f"{done:.1f} done, {left:.1f} left"}

    def blocked(self, run: RunSpec) -> bool:
        """Whether a run it depends on failed, is blocked, or is a source that failed its gate."""
        return any(
            self.status.get(d) in (RunStatus.FAILED, RunStatus.BLOCKED) or d in self.gated for d in run.depends_on
        )

    def waits_for_gate(self, run: RunSpec) -> bool:
        """Whether a source it depends on has a gate and has not finished: it cannot be handed on yet."""
        return any(d in self.gates and d not in self.status for d in run.depends_on)

    def _check_gate(self, run: RunSpec) -> None:
        """Hold a complete source to its gate (ftlkit.study.gate): one that fails blocks its transfers."""
        folder = self.root / run.out
        if not run_files.is_complete(folder):
            folder = self.report_root / run.out  # complete only in the published study
        if run.gate is None:
            return
        failure = gate_failure(folder, run.gate, run.budget)
        if failure is not None:
            self.gated[run.name] = failure
            tqdm.write(f"GATE: {failure}; its transfers do not start")

    def ready(self, run: RunSpec) -> bool:
        """Whether every run it depends on is complete."""
        return all(self.status.get(d) in (RunStatus.DONE, RunStatus.SKIPPED) for d in run.depends_on)
