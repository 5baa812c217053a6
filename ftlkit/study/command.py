"""The study's command line, `python -m ftlkit study` and `sweep` (ftlkit.__main__ dispatches to it): its
options, the study run or described, and the stop at SIGTERM."""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path

from ftlkit.config import parse_set
from ftlkit.paths import project_path
from ftlkit.training.run_files import RunStatus


def add_options(p: argparse.ArgumentParser) -> None:
    """The options of `python -m ftlkit study` and `sweep`."""
    p.add_argument("--profile", required=True, help="grid section and run config (params/<profile>.yaml)")
    p.add_argument(
        "--out",
        default=None,
        help="the study folder (default outputs/<profile>); on a Ray cluster "
        "of several machines, a path on a filesystem that every node shares",
    )
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="local: a process pool on this machine; ray: one Ray task per run, on the cluster at "
        "--address or on a local Ray instance",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="ADDR",
        help="a running Ray cluster, e.g. auto or HOST:6379 (--backend ray); default: start a local one",
    )
    p.add_argument(
        "--max-parallel",
        type=int,
        default=None,
        metavar="N",
        help="runs executed at the same time (local: default the grid section's max_parallel, "
        "else 1; ray: default as many as the cluster's resources hold)",
    )
    p.add_argument("--retries", type=int, default=1, help="attempts after a failed one, per run")
    p.add_argument(
        "--results",
        default=None,
        metavar="DIR",
        help="the published study (default: the grid section's `results`, if any): runs complete "
        "there are skipped, runs that complete are published there, the report is made there",
    )
    p.add_argument(
        "--rerun-changed",
        action="store_true",
        help="remove a run folder (local or published) that holds another configuration than the grid "
        "asks, and run it again; without it such a folder stops the study (exit 2)",
    )
    p.add_argument("--dry-run", action="store_true", help="print the runs, dependencies and compute; run nothing")
    p.add_argument("--json", default=None, metavar="FILE", help="write the list of runs to FILE as JSON")
    p.add_argument(
        "--bench",
        default=None,
        metavar="FILE",
        help="the JSON of python -m ftlkit.investigations.bench --json FILE: its hours per 1e6 environment steps "
        "price the --dry-run (default: a constant table per profile)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a key of the grid section for this invocation, e.g. seeds=[0,1] or "
        "target_steps=2e4 (YAML values; the dry run and the study print it)",
    )


def command(args: argparse.Namespace) -> int:
    """`python -m ftlkit study|sweep`: the grid expanded, described (--dry-run) or executed; the exit code (faults
    of ftlkit.errors.EXIT_CODES propagate to the command line, which reports them as one line)."""
    from ftlkit import study

    overrides = parse_set(args.set)
    grid = study.grid_with(args.grid, args.profile, overrides)
    runs = study.expand(grid, args.profile)
    if overrides:
        print(
            f"grid {args.profile} with --set "
            + ", ".join(f"{k}={v!r}" for k, v in overrides.items())
            + " (this invocation only)"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(study.runs_json(runs), indent=1))
    section = study.load_grid(grid, args.profile)
    max_parallel = (
        args.max_parallel
        if args.max_parallel is not None
        else (section.get("max_parallel") if args.backend == "local" else None)
    )
    if args.dry_run:
        print(study.describe(runs, args.bench, max_parallel))
        return 0
    results = args.results or section.get("results")
    results = None if results is None else project_path(results)
    root = Path(args.out or f"outputs/{args.profile}")
    stop = signal.signal(signal.SIGTERM, lambda *_: stop_study(runs, root, results))
    try:
        status = study.run_study(
            runs, root, max_parallel, args.retries, args.backend, args.address, results, args.rerun_changed
        )
    finally:
        signal.signal(signal.SIGTERM, stop)
    counts = {s: sum(v == s for v in status.values()) for s in RunStatus}
    print("study: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    if status.get("report") in (RunStatus.DONE, RunStatus.SKIPPED):
        print(f"report: {(results if results is not None else root).resolve() / 'report.html'}")
    return 1 if counts[RunStatus.FAILED] or counts[RunStatus.BLOCKED] else 0


def stop_study(runs: list, root: Path, results: Path | None) -> None:
    """At SIGTERM: one line of what is complete and how to resume, a local Ray instance stopped, then the
    signal's own end; the runs being executed die with the study (PR_SET_PDEATHSIG) and resume from their
    last checkpoint."""
    from tqdm import tqdm

    from ftlkit.study.ray_backend import stop_started_ray
    from ftlkit.training.run_files import has_manifest, is_complete

    trained = [r for r in runs if r.kind != "report"]
    complete = sum(
        is_complete(root / r.out) or (results is not None and has_manifest(results / r.out)) for r in trained
    )
    tqdm.write(
        f"study: stopped by SIGTERM; {complete} of {len(trained)} runs complete in {root.resolve()}"
        f"{'' if results is None else f' or {results}'}; the runs that were running resume from their last "
        f"checkpoint: rerun the same command to resume",
        file=sys.stderr,
    )
    stop_started_ray()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)
