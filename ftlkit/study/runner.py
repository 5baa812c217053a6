"""run_study: a study's runs in dependency order, on the local pool or the ray backend."""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
from collections.abc import Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ftlkit.errors import ConfigError
from ftlkit.locks import exclusive_lock
from ftlkit.study import publish
from ftlkit.study.estimates import check_max_parallel, run_hours
from ftlkit.study.execute import Progress, execute_run, is_up_to_date
from ftlkit.study.ray_backend import run_ray
from ftlkit.study.spec import RunSpec, dependency_order, planned_config, run_memory
from ftlkit.training import memory, run_files
from ftlkit.training.run_files import RunStatus

BACKENDS = ("local", "ray")


def check_parallel_memory(runs: Iterable[RunSpec], max_parallel: int) -> None:
    """Refuse a max_parallel whose largest runs, run at the same time, need more memory than this machine has free."""
    needs = sorted(((run_memory(run), run.name) for run in runs), reverse=True)
    free = memory.available_bytes()
    need = sum(n for n, _ in needs[:max_parallel])
    if need > free:
        fits = max((k for k in range(len(needs) + 1) if sum(n for n, _ in needs[:k]) <= free), default=0)
        largest = ", ".join(f"{name} {memory.size_text(n)}" for n, name in needs[:max_parallel])
        advice = f"use --max-parallel {fits} or less" if fits else "even the largest run alone does not fit"
        raise ConfigError(
            f"max_parallel: {max_parallel} runs at a time need up to {memory.size_text(need)} of memory "
            f"({largest}), more than the {memory.size_text(free)} available on this machine; {advice}"
        )


def run_study(
    runs: Iterable[RunSpec],
    root: str | Path,
    max_parallel: int | None = None,
    retries: int = 1,
    backend: str = "local",
    address: str | None = None,
    results: str | Path | None = None,
    rerun_changed: bool = False,
) -> dict[str, RunStatus]:
    """Execute runs in dependency order into root; returns each run's status.

    Statuses (ftlkit.training.run_files.RunStatus): 'skipped' (complete before), 'done', 'failed' (after
    1 + retries attempts) and 'blocked' (a run it depends on failed). Up to max_parallel runs at a
    time (local: default 1; ray: default as many as the cluster's resources hold). address: a running Ray cluster
    (ray backend only); without it a local Ray instance is started and shut down at the end.

    results: a published study (ftlkit.study.publish). A run published there complete is skipped, a
    transfer whose source is published there starts from it, every run that completes is
    published there at once (a complete run that it lacks first: an earlier publish failed), and
    the report is made from that folder. A published run that does not match its manifest is
    refused (CorruptFileError); a fault of a publish (a full disk, a folder that cannot be written)
    starts no further run and is raised once the running ones end.

    One study at a time: the study folder and the results folder are locked for the whole study
    (RunLockedError). A run folder, local or published, is skipped only if it holds the configuration
    that the grid asks (the comparison of RunDir.check_compatible); one that holds another is refused
    (ConfigError naming the keys) or, with rerun_changed, removed and run again.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend: '{backend}' is not available; allowed: {', '.join(BACKENDS)}")
    check_max_parallel(max_parallel)
    if retries < 0:
        raise ConfigError(f"retries: must be >= 0; got {retries}")
    if address is not None and backend != "ray":
        raise ConfigError("address: only the ray backend connects to a cluster (--backend ray)")
    order = dependency_order(runs)
    by_name = {r.name: r for r in order}
    root = Path(root).resolve()
    results = None if results is None else Path(results).resolve()
    if results is not None:
        publish.check_apart(root, results, "results")
    if backend == "local":
        check_parallel_memory([run for run in order if not is_up_to_date(run, root, by_name)], max_parallel or 1)
    with contextlib.ExitStack() as locks:
        locks.enter_context(
            exclusive_lock(root / run_files.STUDY_LOCK_FILE, f"the study folder {root}", "out", remove=True)
        )
        if results is not None:
            locks.enter_context(publish.results_lock(results, "results"))
        for run in order:
            if run.kind != "report":
                _check_existing(run, by_name, root, results, rerun_changed)
        return _run_all(order, by_name, root, max_parallel, retries, backend, address, results)


def _run_all(
    order: list[RunSpec],
    by_name: Mapping[str, RunSpec],
    root: Path,
    max_parallel: int | None,
    retries: int,
    backend: str,
    address: str | None,
    results: Path | None,
) -> dict[str, RunStatus]:
    """run_study's runs, its folders locked and checked."""
    progress = Progress(order, root, retries, results)
    progress.hours = run_hours(order)
    if results is not None:
        order = [from_published(run, by_name, root, results) for run in order]
        progress.on_done = lambda run: publish.publish_run(root / run.out, results / run.out)
    report = [r for r in order if r.kind == "report" and results is not None]
    with progress.bar:
        pending = []
        for run in order:
            if is_up_to_date(run, root, by_name) or (
                run.kind != "report" and results is not None and publish.is_published(results / run.out)
            ):
                progress.finish(run, RunStatus.SKIPPED)
            elif run not in report:
                pending.append(run)
        if pending and backend == "local":
            _run_local(pending, root, max_parallel or 1, retries, progress)
        elif pending:
            run_ray(pending, root, max_parallel, retries, address, progress)
        if progress.fault is not None:
            raise type(progress.fault)(f"{progress.fault}; the study started no run after it") from progress.fault
        for run in report:  # the published study's report, from the results folder alone
            assert results is not None  # report holds runs only where results is given
            if is_up_to_date(run, results, by_name):
                progress.finish(run, RunStatus.SKIPPED)
            elif progress.blocked(run) or not progress.ready(run):
                progress.finish(run, RunStatus.BLOCKED)
            else:
                progress.finish(run, RunStatus.DONE if execute_run(run, results, retries) else RunStatus.FAILED)
    return progress.status


def asked_params(run: RunSpec, runs: Mapping[str, RunSpec]) -> dict[str, Any] | None:
    """The params.yaml that the run's notebook writes (ftlkit.training.run_files.resolved_params), as published
    (publish.portable_params); None for a run that trains nothing of ftlkit's (planned_config None)."""
    cfg = planned_config(run)
    if cfg is None:
        return None
    source = runs[run.depends_on[0]] if run.kind == "transfer" else None
    params = run_files.resolved_params(
        cfg, None if source is None else list(source.tasks), None if source is None else source.kind
    )
    return publish.portable_params(params)


def _check_existing(
    run: RunSpec, runs: Mapping[str, RunSpec], root: Path, results: Path | None, rerun_changed: bool
) -> None:
    """Refuse, or with rerun_changed remove, the run's folders (local, published) that hold another
    configuration than asked; publish a complete local run that results lacks (its publish failed)."""
    asked = asked_params(run, runs)
    folders = [root / run.out] + ([results / run.out] if results is not None else [])
    for folder in folders:
        if asked is None or not (folder / run_files.PARAMS_FILE).exists():
            continue
        if folder.parent == results and not publish.is_published(folder):
            continue  # an interrupted publish: published again below, or when the run completes
        held = publish.portable_params(run_files.read_params(folder))
        differ = run_files.config_differences(held, asked)
        if differ and not rerun_changed:
            rows = "; ".join(f"{k}: folder has {held.get(k)!r}, grid asks {asked.get(k)!r}" for k in differ)
            raise ConfigError(
                f"{run.name}: {folder} holds a run with another configuration ({rows}); remove "
                f"it, or pass --rerun-changed to run it again as the grid asks"
            )
        if differ:
            shutil.rmtree(folder)
            tqdm.write(f"removed {folder}: it held another configuration ({', '.join(differ)}); {run.name} runs again")
    if results is not None and run_files.is_complete(root / run.out) and not publish.is_published(results / run.out):
        publish.publish_run(root / run.out, results / run.out)
        tqdm.write(f"published {run.name} (complete in {root}, not in {results})")


def from_published(run: RunSpec, runs: Mapping[str, RunSpec], root: Path, results: Path) -> RunSpec:
    """A transfer whose source is complete only in the published study starts from the published source.
    (The report needs nothing: executed in the results folder, its root "." is that folder.)"""
    if run.kind != "transfer":
        return run
    source = runs[run.depends_on[0]]
    if run_files.is_complete(root / source.out) or not publish.is_published(results / source.out):
        return run
    return dataclasses.replace(run, parameters={**run.parameters, "source": str(results / source.out)})


def _run_local(pending: list[RunSpec], root: Path, max_parallel: int, retries: int, progress: Progress) -> None:
    """The pending runs (in dependency order) in a pool of max_parallel papermill processes; none starts
    after a fault of publishing (progress.fault)."""
    running: dict[Future, RunSpec] = {}
    with ThreadPoolExecutor(max_parallel) as pool:
        while running or (pending and progress.fault is None):
            for run in list(pending) if progress.fault is None else []:
                if progress.blocked(run):
                    pending.remove(run)
                    progress.finish(run, RunStatus.BLOCKED)
                elif progress.ready(run) and len(running) < max_parallel:
                    pending.remove(run)
                    running[pool.submit(execute_run, run, root, retries)] = run
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                run = running.pop(future)
                progress.finish(run, RunStatus.DONE if future.result() else RunStatus.FAILED)
