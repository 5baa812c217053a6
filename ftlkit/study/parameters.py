"""A notebook's parameters after papermill's injection, checked and resolved against the project root."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from ftlkit.config import PROFILE_SUFFIXES, coerce
from ftlkit.errors import ConfigError, one_line
from ftlkit.paths import project_path, repo_relative
from ftlkit.training.run_files import PARAMS_FILE
from ftlkit.transfer.plans import DEFAULT_PLAN

NOTEBOOK_RUNS = "outputs/notebooks"  # the notebooks' own run folders (relative to the project root)
SMOKE_SOURCE = "outputs/smoke/source_halfcheetah+hopper_s0"  # run_smoke.sh's source, 02_transfer's default


def _type_name(annotation: Any) -> tuple[str, bool]:
    """(type name, whether None is allowed) of a parameter annotation: float, 'Optional[int]', ..."""
    text = annotation if isinstance(annotation, str) else annotation.__name__
    if text.startswith("Optional[") and text.endswith("]"):
        return text[len("Optional[") : -1], True
    return text, False


def _parameter_value(name: str, value: Any, annotation: Any) -> Any:
    """A papermill value converted to the declared type (config.coerce), or a ConfigError."""
    kind, optional = _type_name(annotation)
    if kind in ("path", "profile") and value is not None:  # relative: to the project root, wherever the kernel runs
        if not isinstance(value, (str, os.PathLike)):
            raise ConfigError(f"{name}: expected {'None or ' if optional else ''}a {kind}; got {value!r}")
        return project_path(value) if kind == "path" else project_profile(str(value))
    return coerce(name, value, "str" if kind in ("path", "profile") else kind, optional)


def notebook_parameters(namespace: dict[str, Any], before: set[str]) -> SimpleNamespace:
    """A notebook's parameters after papermill's injection, checked; raises a ConfigError naming the parameter.

    The `parameters` cell declares each parameter with a type annotation (`omega: float = 0.2`);
    papermill injects the given values as plain assignments after it, also for names the
    notebook does not declare (it only warns). `before` is set(globals()) from the cell before
    the parameters cell: every new public name must be a declared parameter.

    A `"path"` parameter becomes an absolute Path, a relative one taken against the project root
    (paths.project_path); a `"profile"` one stays a name from params/ or becomes an absolute YAML
    path (project_profile). So a notebook runs alike from JupyterLab (whose kernel starts in
    notebooks/), from papermill at the repository root or with any --cwd.
    """
    one_line_faults()
    declared = namespace.get("__annotations__", {})
    unknown = sorted(n for n in set(namespace) - before if not n.startswith("_") and n not in declared)
    if unknown:
        raise ConfigError(f"unknown notebook parameter(s) {', '.join(unknown)}; allowed: {', '.join(declared)}")
    return SimpleNamespace(
        **{name: _parameter_value(name, namespace[name], annotation) for name, annotation in declared.items()}
    )


def project_profile(profile: str) -> str:
    """A run config: a name from params/ as given; a YAML file's path, relative to the project root
    like every notebook path, made absolute."""
    return str(project_path(profile)) if Path(profile).suffix in PROFILE_SUFFIXES else profile


def one_line_faults() -> None:
    """In the running IPython kernel: a fault that the command line reports as one `error:` line
    (ftlkit.errors.EXIT_CODES: bad input, a locked folder, a full disk, a corrupt file) shows as
    that line, without a traceback; any other exception keeps its traceback (a crash)."""
    from IPython import get_ipython

    from ftlkit.errors import EXIT_CODES

    shell = get_ipython()
    if shell is not None:
        shell.set_custom_exc(tuple(EXIT_CODES), _one_line)


def _one_line(shell, etype, value, tb, tb_offset=None) -> list[str]:
    """IPython's custom exception handler: the error output is one line, `error: <message>`."""
    lines = [one_line(value)]
    shell._showtraceback(etype, value, lines)
    return lines


def source_run_folder(tasks: list[str], seed: int) -> Path:
    """01_source's default run folder, named as a study names it: source_<tasks>_s<seed> (one task:
    baseline_<task>_s<seed>) in outputs/notebooks/."""
    kind = "source" if len(tasks) > 1 else "baseline"
    return project_path(NOTEBOOK_RUNS) / f"{kind}_{'+'.join(tasks)}_s{seed}"


def transfer_run_folder(source: Path, target: str, omega: float, seed: int, plan: str) -> Path:
    """02_transfer's default run folder: one per source, target, plan, omega and seed, so that a second
    omega or seed never meets the first one's folder: outputs/notebooks/transfer_<target>_from_<source
    folder>_w<omega>_s<seed> (plan paper; another plan adds _<plan>)."""
    plan_part = "" if plan == DEFAULT_PLAN else f"_{plan}"
    return project_path(NOTEBOOK_RUNS) / f"transfer_{target}_from_{source.name}{plan_part}_w{omega:g}_s{seed}"


def notebook_source(source: Path) -> Path:
    """02_transfer's source run folder, or a ConfigError naming the command that makes it (01_source)."""
    if (source / PARAMS_FILE).exists():
        return source
    shown = repo_relative(source)
    made = "bash run_smoke.sh (at the repository root) or " if shown == SMOKE_SOURCE else ""
    raise ConfigError(
        f"source: {shown} is not a run folder yet; make it first with {made}papermill "
        f"01_source.ipynb source.ipynb -p out {shown} (in notebooks/; -p tasks and -p profile for "
        f"another source)"
    )


def next_step(run: Path, tasks: list[str]) -> str:
    """01_source's last line: how 02_transfer takes the run it made (a baseline: how the report uses it)."""
    from ftlkit import paper

    shown = repo_relative(run)
    if len(tasks) == 1:
        return (
            f"{shown} is a from-scratch baseline of {tasks[0]}: 04_report.ipynb compares the transfers to "
            f"{tasks[0]} with it when both are below its root folder"
        )
    targets = [t for t in paper.SOURCE_SETS if any(set(s) == set(tasks) for s in paper.source_sets(t))]
    target = targets[0] if targets else "TASK"
    return (
        f"{shown} is a source run: transfer it with (in notebooks/) papermill 02_transfer.ipynb transfer.ipynb "
        f"-p source {shown} -p target {target} -p omega 0.2"
        + (f" (the paper transfers these tasks to {', '.join(targets)})" if targets else "")
    )
