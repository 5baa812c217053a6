"""Command line: `python -m ftlkit train|transfer|study|sweep ...` (see README.md)."""

from __future__ import annotations

import argparse
import sys
import traceback
import warnings
from pathlib import Path

from ftlkit import paper
from ftlkit.config import parse_set
from ftlkit.errors import (
    EXIT_CODES,
    NON_FINITE_EXIT_CODE,
    ConfigError,
    NonFiniteError,
    RunLockedError,
    RunWarning,
    exit_code,
    notebook_error,
    one_line,
)
from ftlkit.investigations import evidence, jumpstart, plateau
from ftlkit.study import GRID, reproduce
from ftlkit.study import command as study_command
from ftlkit.training.run_files import EVAL_FILE, LOG_FILE
from ftlkit.transfer.plans import PLANS

_PYTHON_FORMAT_WARNING = warnings.formatwarning


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the profile's)")
    p.add_argument("--out", required=True, help="run folder; rerunning on it resumes")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ftlkit", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="a source (several tasks) or from-scratch (one task) run")
    p.add_argument("--params", default="smoke", help="profile name in params/ or a YAML path")
    p.add_argument("--tasks", default=None, help="comma-separated short task names")
    _common(p)
    p = sub.add_parser("transfer", help="a target run initialised from a finished source run")
    p.add_argument("--source", required=True, help="the source run folder")
    p.add_argument("--target", required=True, help="target task short name")
    p.add_argument(
        "--omega",
        type=float,
        default=None,
        help=f"fraction omega in [0, 1] (default: the paper's {paper.HEADLINE_OMEGA})",
    )
    p.add_argument(
        "--plan", default=None, choices=tuple(PLANS), help="transfer plan (ftlkit/transfer/plans.py; default: paper)"
    )
    p.add_argument(
        "--allow-single-source",
        action="store_true",
        help="accept a finished single-task run (a baseline or a transfer) as the source",
    )
    p.add_argument(
        "--params", default=None, help="profile or YAML (default: the source run's profile, with its model sizes)"
    )
    _common(p)
    p = sub.add_parser("evaluate", help="runs' checkpointed policies against a random policy")
    p.add_argument("--run", required=True, action="append", help="a run folder (repeat for several runs)")
    p.add_argument("--episodes", type=int, default=10, help="episodes of each task and policy")
    p.add_argument(
        "--plot",
        default=None,
        metavar="FILE",
        help="also draw each run's evaluation curve beside its final and a random policy (PNG, SVG, PDF)",
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="also write each run's episode and open-loop prediction videos to RUN/videos/ (GIF)",
    )
    p = sub.add_parser("study", help="a whole study of a grid section through papermill, the report last")
    p.add_argument("--grid", default=str(GRID), help="the grid YAML (default params/grid.yaml)")
    study_command.add_options(p)
    p = sub.add_parser("publish", help="copy the light files of a study's complete runs into a results folder")
    p.add_argument("--study", required=True, help="the study folder, e.g. outputs/cpu")
    p.add_argument("--to", required=True, help="the results folder, e.g. results/cpu")
    p = sub.add_parser("manifest", help="give the runs of a results folder published without a manifest theirs")
    p.add_argument("--root", required=True, help="the results folder, e.g. results/cpu")
    p = sub.add_parser("report", help="render a study folder's (or a published study's) report")
    p.add_argument("--profile", required=True, help="the grid section whose report parameters apply")
    p.add_argument("--root", required=True, help="the study or results folder, e.g. results/cpu")
    p.add_argument("--grid", default=str(GRID), help="the grid YAML (default params/grid.yaml)")
    p = sub.add_parser(
        "finding",
        help="print a rendered report's transfer metrics and paired comparisons as Markdown tables (docs/findings.md)",
    )
    p.add_argument("--root", required=True, help="the study or results folder of the report, e.g. results/cpu")
    p = sub.add_parser("power", help="the seeds each comparison needs: the power of the finding's test, simulated")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--root", help="the study or results folder of a rendered report, e.g. results/cpu")
    source.add_argument("--paper", action="store_true", help="the paper's tables (ftlkit/paper_results.csv, 3 seeds)")
    p.add_argument("--simulations", type=int, default=None, help="simulated studies per seed count (default 1000)")
    p = sub.add_parser("plateau", help="the pendulum plateau factorial (ftlkit.investigations.plateau)")
    plateau.add_arguments(p)
    p = sub.add_parser(
        "evidence",
        help="the learning check of this code: cpu baselines against random (ftlkit.investigations.evidence)",
    )
    evidence.add_arguments(p)
    p = sub.add_parser(
        "jumpstart",
        help="a transfer's step-0 agent beside its fresh one: returns, actions and reward "
        "terms (ftlkit.investigations.jumpstart)",
    )
    jumpstart.add_arguments(p)
    p = sub.add_parser(
        "balance",
        help="what each task of multi-task runs got of the data: episodes, environment "
        "steps, share of the updates' sampled steps (ftlkit.study.gate.task_balance)",
    )
    p.add_argument("--run", required=True, action="append", help="a run folder with its replay (repeat for several)")
    p.add_argument("--csv", default=None, metavar="FILE", help="also write the table to FILE")
    p.add_argument(
        "--losses",
        type=int,
        default=0,
        metavar="BATCHES",
        help="also each task's world-model terms, imagined return and policy statistics on BATCHES "
        "replay batches of its own episodes, with the run's final weights (task_losses)",
    )
    p = sub.add_parser(
        "reproduce",
        help="rerun a published or local run from its params.yaml and compare its "
        "eval.csv row by row (ftlkit.study.reproduce)",
    )
    reproduce.add_arguments(p)
    p = sub.add_parser("sweep", help="the same as study, with the grid first")
    p.add_argument("grid", help="the grid YAML, e.g. params/grid.yaml")
    study_command.add_options(p)
    args = parser.parse_args(argv)
    if args.command in ("study", "sweep"):
        try:
            return study_command.command(args)
        except tuple(EXIT_CODES) as err:
            return _fault(err, exit_code(err), None)
    if args.command == "reproduce":
        try:
            return reproduce.command(args)
        except tuple(EXIT_CODES) as err:
            return _fault(err, exit_code(err), None)
    if args.command in ("publish", "manifest", "report"):
        return _publish_or_report(args)
    if args.command in ("plateau", "evidence", "jumpstart", "finding", "power", "balance"):
        try:
            if args.command == "finding":
                return _finding(args.root)
            if args.command == "power":
                return _power(args.root, args.paper, args.simulations)
            if args.command == "balance":
                return _balance(args.run, args.csv, args.losses)
            return {"plateau": plateau, "evidence": evidence, "jumpstart": jumpstart}[args.command].command(args)
        except tuple(EXIT_CODES) as err:
            return _fault(err, exit_code(err), None)

    from ftlkit.training import experiment  # after parsing: --help stays fast

    try:
        if args.command == "evaluate":
            return _evaluate(args.run, args.episodes, args.plot, args.video)
        overrides = parse_set(args.set)
        if args.command == "train":
            experiment.train_run(args.out, args.params, args.tasks, args.seed, overrides, not args.no_progress)
        else:
            given = {k: v for k, v in (("omega", args.omega), ("plan", args.plan)) if v is not None}
            experiment.transfer_run(
                args.out,
                args.source,
                args.target,
                profile=args.params,
                seed=args.seed,
                overrides=overrides,
                progress=not args.no_progress,
                allow_single_source=args.allow_single_source,
                **given,
            )  # else its defaults
    except NonFiniteError as err:
        return _fault(err, NON_FINITE_EXIT_CODE, getattr(args, "out", None))
    except tuple(EXIT_CODES) as err:
        return _fault(err, exit_code(err), getattr(args, "out", None))
    return 0


def _fault(err: Exception, code: int, out: str | None) -> int:
    """Report a fault as one line and return its exit code. A fault of a run (not bad input, not a
    folder locked by another process) also appends its traceback to the run folder's log.txt."""
    log = Path(out) / LOG_FILE if out is not None and Path(out).is_dir() else None
    if log is not None and not isinstance(err, (ConfigError, RunLockedError)):
        with open(log, "a") as f:
            traceback.print_exception(err, file=f)
        print(one_line(f"{err} (traceback in {log})"), file=sys.stderr)
    else:
        print(one_line(err), file=sys.stderr)
    return code


def _format_warning(message, category, filename, lineno, line=None) -> str:
    """A RunWarning as one `warning: ...` line; any other warning as Python shows it."""
    if issubclass(category, RunWarning):
        return f"warning: {message}\n"
    return _PYTHON_FORMAT_WARNING(message, category, filename, lineno, line)


def _evaluate(runs: list[str], episodes: int, plot: str | None, video: bool = False) -> int:
    import pandas as pd

    from ftlkit.training.experiment import check_evaluable, evaluate_run
    from ftlkit.training.video import check_videoable, write_run_videos

    if plot is not None and Path(plot).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise ConfigError(f"plot: {plot} must end in .png, .svg or .pdf")
    names = [Path(run).name for run in runs]
    if len(set(names)) < len(names):
        raise ConfigError(f"run: the folders' names must differ, they label the runs; got {names}")
    for run in runs:  # every run is checked before any is evaluated
        check_evaluable(run, episodes)
        if video:
            check_videoable(run)
    final = pd.concat([pd.DataFrame(evaluate_run(run, episodes)).assign(run=name) for run, name in zip(runs, names)])
    table = final.groupby(["run", "task", "policy"], sort=False)["return"].agg(["mean", "std", "min", "max", "count"])
    print(table.round(1).to_string())
    if plot is not None:
        from ftlkit.analysis import FIGURE_DPI, plot_policy_evaluation

        curves = pd.concat([pd.read_csv(Path(run) / EVAL_FILE).assign(run=name) for run, name in zip(runs, names)])
        plot_policy_evaluation(curves, final).savefig(plot, dpi=FIGURE_DPI)
        print(f"plot: {plot}")
    for run in runs if video else []:
        for path in write_run_videos(run):
            print(f"video: {path}")
    return 0


def _publish_or_report(args: argparse.Namespace) -> int:
    from ftlkit import study
    from ftlkit.study import publish

    try:
        if args.command == "publish":
            names = publish.publish_study(args.study, args.to)
            print(f"published {len(names)} run(s) into {args.to}" + "".join(f"\n  {n}" for n in names))
            return 0
        if args.command == "manifest":
            names = publish.seal_study(args.root)
            print(f"wrote the manifest of {len(names)} run(s) in {args.root}" + "".join(f"\n  {n}" for n in names))
            return 0
        from ftlkit.analysis import load_evals

        run = study.report_run(args.grid, args.profile)
        root = Path(args.root).resolve()
        if not root.is_dir():
            raise ConfigError(f"root: {args.root} is not a folder")
        with publish.results_lock(root, "root"):
            if load_evals(root).empty:  # every run checked first: its manifest, its eval.csv
                raise ConfigError(f"root: no complete run folders below {root}")
            ok = study.execute_run(run, root)
    except tuple(EXIT_CODES) as err:
        return _fault(err, exit_code(err), None)
    if not ok:
        return _report_fault(root / run.executed, root / run.log)
    print(f"report: {root / 'report.html'}")
    return 0


def _report_fault(executed: Path, log: Path) -> int:
    """A failed report as one line: the fault its notebook stopped on, with that fault's exit code (a crash: 1)."""
    codes = {kind.__name__: code for kind, code in EXIT_CODES.items()} | {"NonFiniteError": NON_FINITE_EXIT_CODE}
    error = notebook_error(executed)
    if error is None or error[0] not in codes:
        cause = "" if error is None else f" ({error[0]}: {error[1]})"
        print(f"report failed{cause}: see {log}", file=sys.stderr)
        return 1
    print(one_line(f"{error[1]} (the report's log: {log})"), file=sys.stderr)
    return codes[error[0]]


def _finding(root: str) -> int:
    from ftlkit.analysis import comparison_finding, finding_table, load_evals

    load_evals(root)  # the runs below root checked as the report checks them: manifests, eval.csv rows
    metrics, comparisons = _read_finding(root)
    print(finding_table(metrics) + "\n\n" + comparison_finding(comparisons))
    return 0


def _read_finding(root: str):
    """A rendered report's transfer metrics and comparisons (analysis.read_finding), its notes printed to stderr."""
    from ftlkit.analysis import read_finding

    metrics, comparisons, notes = read_finding(root)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return metrics, comparisons


def _power(root: str | None, paper_tables: bool, simulations: int | None) -> int:
    from ftlkit.analysis import power

    given = {} if simulations is None else {"simulations": simulations}
    if paper_tables:
        print(power.power_report(power.paper_power(**given), f"{paper.SEEDS} seeds"))
        return 0
    if root is None:
        raise ConfigError("root: give --root (the study or results folder of a rendered report) or --paper")
    _, comparisons = _read_finding(root)
    print(power.power_report(power.study_power(comparisons, **given), "the study's seeds"))
    return 0


def _balance(runs: list[str], csv: str | None, batches: int = 0) -> int:
    import pandas as pd

    from ftlkit.study.gate import task_balance, task_losses

    if batches < 0:
        raise ConfigError(f"losses: must be a number of batches >= 0; got {batches}")
    tables = [task_balance(run) for run in runs]
    if batches:
        tables = [table.merge(task_losses(run, batches), on="task") for table, run in zip(tables, runs)]
    table = pd.concat([t.assign(run=Path(run).name) for t, run in zip(tables, runs)])
    table = table[["run", *table.columns[:-1]]]
    print(table.to_string(index=False, float_format="{:.3f}".format))
    if csv is not None:
        table.to_csv(csv, index=False)
        print(f"table: {csv}")
    return 0


def cli() -> None:
    """The `ftlkit` console script (pyproject.toml): `ftlkit study ...` as `python -m ftlkit study ...`."""
    warnings.formatwarning = _format_warning
    sys.exit(main())


if __name__ == "__main__":
    cli()
