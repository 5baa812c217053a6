"""`python -m ftlkit reproduce RUN [--until STEPS] [--out DIR] [--isa avx2]`: a run trained again from its own
params.yaml (a published run's or a local one), and its new eval.csv compared with the old one row
by row: IDENTICAL (exit 0), or the first row that differs (exit 1).

The rerun takes the run's config as it is (a transfer's source: the folder its params name, beside
the run in a published study); `--until STEPS` stops it at STEPS environment steps, a prefix of
the run (a multiple of eval_every: its evaluations are the old run's first ones). `precision: auto`
takes the precision the run's sessions.csv records. Before it starts, it warns where this machine
differs from what sessions.csv records (the code's commit, the CPU, torch); after it, where the
precision does. Identical rows are expected only on the same
code, torch, CPU kernels and precision (docs/runs.md). `--isa avx2` reruns under the AVX2 limits the
published studies trained with (ftlkit.cpu.ISA_LIMITS, in a new process, as `bench --isa` does); on an
AVX-512 CPU without them, a run whose sessions recorded float32 on the CPU gets a warning that says so.
"""

from __future__ import annotations

import argparse
import csv
import sys
import warnings
from pathlib import Path

from ftlkit.errors import ConfigError, RunWarning
from ftlkit.training.run_files import EVAL_FILE, PARAMS_FILE, SESSIONS_FILE, params_config, read_params

PROVENANCE = ("code", "cpu", "torch")  # sessions.csv's columns that decide identical numbers, with precision


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="the run folder to reproduce, e.g. results/cpu-halfcheetah/baseline_halfcheetah_s1")
    p.add_argument(
        "--until",
        type=int,
        default=None,
        metavar="STEPS",
        help="rerun the first STEPS environment steps only (default: the whole budget)",
    )
    p.add_argument("--out", default=None, help="the new run folder (default outputs/reproduce/<run>)")
    p.add_argument(
        "--isa",
        default=None,
        metavar="avx2",
        help="rerun with torch's kernels, oneDNN and MKL limited to this instruction set, as the "
        "published studies trained (avx2; ftlkit.cpu.ISA_LIMITS)",
    )


def check_run(run: Path, until: int | None) -> dict:
    """The run's params, after checking it has what a rerun compares (params.yaml, eval.csv) and a sane --until."""
    for name in (PARAMS_FILE, EVAL_FILE):
        if not (run / name).is_file():
            raise ConfigError(f"run: {run} has no {name}; give a run folder (one with params.yaml and eval.csv)")
    params = read_params(run)
    if until is not None and not (
        0 < until <= params["steps"] and (until % params["eval_every"] == 0 or until == params["steps"])
    ):
        raise ConfigError(
            f"until: must be a multiple of eval_every ({params['eval_every']}) in [1, "
            f"{params['steps']}] (the run's budget), so that its evaluations are the run's; got {until}"
        )
    return params


def recorded_precision(params: dict, recorded: list[dict[str, str]]) -> dict[str, str]:
    """The precision to rerun in: `precision: auto` as the run's sessions resolved it (float32 on a CPU
    without fast bf16), so that a machine that resolves auto otherwise reruns as the run ran."""
    precisions = {row["precision"] for row in recorded if row.get("precision")}
    return {"precision": precisions.pop()} if params.get("precision") == "auto" and len(precisions) == 1 else {}


def sessions(run: Path) -> list[dict[str, str]]:
    path = run / SESSIONS_FILE
    return list(csv.DictReader(path.open())) if path.is_file() else []


def differences(recorded: list[dict[str, str]], here: dict[str, str], columns) -> list[str]:
    """'column: run X, here Y' for each column whose recorded values are not all this machine's."""
    out = []
    for column in columns:
        values = sorted({row.get(column, "") for row in recorded})
        if values and values != [here[column]]:
            out.append(f"{column}: the run {', '.join(values)}, here {here[column]}")
    return out


def isa_note(recorded: list[dict[str, str]], limit: str | None, avx512: bool) -> str | None:
    """Where this CPU has AVX-512 and runs without ISA limits (limit: cpu.isa_limit()) and the run's sessions
    recorded float32 on the CPU: that the published studies trained so on AVX2 kernels, and how to rerun so."""
    from ftlkit.cpu import ISA_LIMITS

    on_cpu_float32 = bool(recorded) and all(
        (row.get("device"), row.get("precision")) == ("cpu", "float32") for row in recorded
    )
    if limit is not None or not avx512 or not on_cpu_float32:
        return None
    variables = " ".join(f"{key}={value}" for key, value in ISA_LIMITS["avx2"].items())
    return (
        "the run's sessions recorded float32 on the CPU, and this CPU has AVX-512: where the run trained on "
        "AVX2 kernels, as the published studies did (docs/runs.md), this CPU's kernels differ in the last bits; "
        f"rerun with --isa avx2 (or export {variables}) for the AVX2 kernels"
    )


def limited_rerun(args: argparse.Namespace) -> int | None:
    """With --isa, where this process is not already limited to it: reproduce run anew under the limits (the
    libraries read them as they load), its exit status; else None."""
    from ftlkit import cpu

    if args.isa is None:
        return None
    if args.isa not in cpu.ISA_LIMITS:
        raise ConfigError(f"isa: must be one of {', '.join(sorted(cpu.ISA_LIMITS))}; got {args.isa!r}")
    if cpu.isa_limit() == args.isa:
        return None
    options = [
        *(["--until", str(args.until)] if args.until is not None else []),
        *(["--out", str(args.out)] if args.out is not None else []),
        "--isa",
        args.isa,
    ]
    return cpu.run_limited(args.isa, [sys.executable, "-m", "ftlkit", "reproduce", str(args.run), *options])


def compare_evals(old: Path, new: Path) -> tuple[bool, str]:
    """Whether each row of the new eval.csv is the old one's row (the old may go on past it), and the
    verdict: IDENTICAL, or the first row that differs in both versions."""
    old_rows, new_rows = old.read_text().splitlines(), new.read_text().splitlines()
    for i, row in enumerate(new_rows):
        if i >= len(old_rows) or row != old_rows[i]:
            was = old_rows[i] if i < len(old_rows) else "(no such row)"
            return False, f"DIFFERS at row {i} of eval.csv ({new_rows[0]}):\n  the run: {was}\n  rerun:   {row}"
    return True, f"IDENTICAL: {len(new_rows) - 1} evaluation rows ({len(old_rows) - len(new_rows)} more in the run)"


def command(args: argparse.Namespace) -> int:
    import torch

    from ftlkit import cpu
    from ftlkit.training import memory
    from ftlkit.training.experiment import finished_source, source_state
    from ftlkit.training.provenance import code_version, cpu_model
    from ftlkit.training.train import train

    run = Path(args.run)
    params = check_run(run, args.until)
    out = Path(args.out or Path("outputs") / "reproduce" / run.resolve().name)
    if out.resolve() == run.resolve():
        raise ConfigError(f"out: {out} is the run itself; give another folder")
    status = limited_rerun(args)
    if status is not None:
        return status
    recorded = sessions(run)
    here = {"code": code_version(), "cpu": cpu_model(), "torch": torch.__version__}
    for line in differences(recorded, here, PROVENANCE):
        warnings.warn(f"{line}: identical numbers are not expected", RunWarning, stacklevel=2)
    note = isa_note(recorded, cpu.isa_limit(), cpu.has_avx512())
    if note:
        warnings.warn(note, RunWarning, stacklevel=2)
    values = {**recorded_precision(params, recorded), **({} if args.until is None else {"steps": args.until})}
    source_weights = source_tasks = None
    if params["kind"] == "transfer":
        source = Path(params["source"])
        source = source if source.is_absolute() else run.resolve().parent / source
        finished_source(source)
        values["source"] = str(source)
        source_weights, source_tasks = source_state(source), params["source_tasks"]
    cfg = params_config({**params, **values})
    memory.check_fits(cfg)
    train(cfg, str(out), source_weights, source_tasks, source_kind=params.get("source_kind"))
    for line in differences(recorded, {"precision": sessions(out)[-1]["precision"]}, ("precision",)):
        warnings.warn(f"{line}: identical numbers are not expected", RunWarning, stacklevel=2)
    identical, verdict = compare_evals(run / EVAL_FILE, out / EVAL_FILE)
    print(verdict)
    return 0 if identical else 1
