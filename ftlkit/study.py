"""Studies: a grid of runs with dependencies, each run executed as its papermill notebook.

A grid section (params/grid.yaml, one per profile) gives each target task its source sets,
the omegas, the seeds and the budgets. `expand` turns it into runs:

    source    one multi-task run per distinct source set; a set shared by two targets (same
              tasks in any order, same seed and profile) is trained once
    baseline  one from-scratch run per target and seed
    transfer  one run per target, source set, omega and seed; depends on its source
    report    notebooks/04_report.ipynb over the whole study folder; depends on every run

`run_study` executes each run as its notebook (01_source for sources and baselines,
02_transfer for transfers, 04_report last) with the study folder as working directory, on a
backend that only decides where and when `execute_run` happens. A run's paths (PATH_PARAMETERS)
are kept relative to the study folder, so that the folder can move, and given to its notebook
as absolute paths below the folder where it is now (`notebook_arguments`):

    local     a pool of max_parallel papermill processes on this machine
    ray       one Ray task per run, asking for the run's resources (num_cpus, num_gpus: the grid's
              `resources`; memory: its estimate, ftlkit.memory); a task receives the ObjectRefs of
              the runs it depends on, so Ray starts it once they are finished. Connects to a
              running cluster (address) or starts a local instance that listens on loopback only. On several machines the study folder must be on a
              filesystem that every node shares, and ftlkit installed at the same path on each.

    ROOT/<name>/          the run folder (ftlkit.runs), plus notebook.ipynb (executed) and log.txt
    ROOT/report.ipynb     the executed report, ROOT/report.html its rendering, ROOT/report.log
    ROOT/tables/, ROOT/figures/   the report's tables (CSV) and figures (PNG)

A run whose folder is complete (its `done` marker; for the report: report.html newer than
every run's marker) is skipped, a partial one resumes from its checkpoint, a failed one is
retried and reported with its folder and log; the runs that depend on it are blocked, the
others go on. Notebooks check their parameters with `notebook_parameters`.

`describe` (--dry-run) adds the compute: environment steps, gradient updates and hours, from the
hours per 1e6 environment steps that `python -m ftlkit.bench --json FILE` projects, or else
from the constant table HOURS_PER_1E6_STEPS.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from functools import cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import yaml
from tqdm import tqdm

from ftlkit import paper, publish, runfolder
from ftlkit.config import PROFILE_SUFFIXES, Config, coerce, make_config, read_yaml
from ftlkit.errors import ConfigError, RunLockedError
from ftlkit.locks import exclusive_lock
from ftlkit.paths import REPO, project_path

GRID = REPO / "params" / "grid.yaml"
NOTEBOOKS = {"source": "notebooks/01_source.ipynb", "baseline": "notebooks/01_source.ipynb",
             "transfer": "notebooks/02_transfer.ipynb", "report": "notebooks/04_report.ipynb"}
KINDS = tuple(NOTEBOOKS)
BACKENDS = ("local", "ray")
PAPER_OMEGAS = paper.OMEGAS  # the name of before
GRID_KEYS = ("targets", "omegas", "seeds", "source_seed", "source_steps", "target_steps", "baseline", "report",
             "overrides", "resources", "results", "max_parallel")
OPTIONAL_GRID_KEYS = ("report", "overrides", "resources", "results", "max_parallel")
# What a run asks of Ray when its grid section has no `resources`; num_gpus 'auto': 1 where the
# cluster has a GPU, else 0. The report always asks for 1 CPU.
DEFAULT_RESOURCES = {"paper": {"num_cpus": 4, "num_gpus": "auto"}, "cpu": {"num_cpus": 2, "num_gpus": 0},
                     "smoke": {"num_cpus": 1, "num_gpus": 0}}
OTHER_RESOURCES = {"num_cpus": 1, "num_gpus": 0}
REPORT_RESOURCES = {"num_cpus": 1, "num_gpus": 0}
# Hours per 1e6 environment steps when no benchmark JSON is given (--bench). cpu and smoke:
# `python -m ftlkit.bench --profile cpu|smoke` on this project's 2-core CPU machine, under load
# (17.8 and 12.3). paper: not measured here; Hafner et al. (Dreamer, 2020) report about 3 hours
# per 1e6 environment steps on one V100 GPU.
HOURS_PER_1E6_STEPS = {"paper": 3.0, "cpu": 18.0, "smoke": 12.0}
KERNEL = "python3"  # the kernelspec of the interpreter that runs papermill (the venv's)
# Ray's own switch for a node that only this machine reaches (its default on macOS and Windows):
# "0" gives the node the address 127.0.0.1, so that its GCS, raylet and agents listen on loopback only.
RAY_LOCAL_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
# The notebook parameters that are paths (declared `name: "path"`): relative to the study folder in
# a RunSpec; a notebook resolves a relative one against the project root (paths.project_path).
PATH_PARAMETERS = ("out", "source", "root")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    name: str                    # unique in a study; also the run folder's name
    kind: str                    # source | baseline | transfer | report
    tasks: tuple[str, ...]       # trained tasks: the source set, or the one target
    omega: float | None          # transfer runs only
    plan: str | None             # transfer runs only
    seed: int | None
    steps: int | None            # budget in environment steps
    depends_on: tuple[str, ...]  # names of runs that must be complete first
    notebook: str                # the notebook that executes the run (relative to the repo)
    parameters: dict[str, Any]   # its papermill parameters; paths (PATH_PARAMETERS) relative to the study folder
    out: str                     # the run folder, relative to the study folder
    resources: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(OTHER_RESOURCES))
    # what the run asks of Ray: num_cpus, num_gpus (a number, or 'auto')

    @property
    def executed(self) -> str:
        """The executed notebook, relative to the study folder."""
        return "report.ipynb" if self.kind == "report" else f"{self.out}/notebook.ipynb"

    @property
    def log(self) -> str:
        """Papermill's log (all attempts), relative to the study folder."""
        return "report.log" if self.kind == "report" else f"{self.out}/log.txt"


# ---------------------------------------------------------------- grids


def load_grid(grid: Mapping | str | Path, profile: str) -> dict[str, Any]:
    """The section `profile` of a grid (a mapping or a YAML path), with every key checked."""
    grids = read_yaml(grid, "grid") if isinstance(grid, (str, Path)) else grid
    if profile not in grids:
        raise ConfigError(f"profile: grid has no section '{profile}'; allowed: {', '.join(grids)}")
    section = dict(grids[profile])
    unknown = sorted(set(section) - set(GRID_KEYS))
    if unknown:
        raise ConfigError(f"grid {profile}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
    missing = [k for k in GRID_KEYS if k not in section and k not in OPTIONAL_GRID_KEYS]
    if missing:
        raise ConfigError(f"grid {profile}: missing key(s) {', '.join(missing)}")
    targets = section["targets"]
    if not isinstance(targets, Mapping) or not targets:
        raise ConfigError(f"grid {profile}: targets must map each target task to a list of source sets")
    for target, sets in targets.items():
        if not isinstance(sets, list) or not all(isinstance(s, list) and len(s) > 1 for s in sets):
            raise ConfigError(f"grid {profile}: targets.{target} must be a list of source sets of 2 or more tasks")
    checks = {"omegas": ("numbers in [0, 1]", lambda v: _is_number(v) and 0 <= v <= 1),
              "seeds": ("integers >= 0", lambda v: _is_number(v, integer=True) and v >= 0)}
    for key, (what, ok) in checks.items():
        values = section[key]
        if not isinstance(values, list) or not values or not all(ok(v) for v in values):
            raise ConfigError(f"grid {profile}: {key} must be a non-empty list of {what}; got {values!r}")
    if not isinstance(section["baseline"], bool):
        raise ConfigError(f"grid {profile}: baseline must be true or false")
    if not isinstance(section.get("results", ""), str):
        raise ConfigError(f"grid {profile}: results must be a folder path (relative to the project root)")
    max_parallel = section.get("max_parallel", 1)
    if not (_is_number(max_parallel, integer=True) and max_parallel >= 1):
        raise ConfigError(f"grid {profile}: max_parallel must be an integer >= 1; got {max_parallel!r}")
    for key in ("report", "overrides"):
        if not isinstance(section.get(key, {}), Mapping):
            raise ConfigError(f"grid {profile}: {key} must be a mapping of names to values")
    section["resources"] = check_resources(section.get("resources", DEFAULT_RESOURCES.get(profile, OTHER_RESOURCES)),
                                           f"grid {profile}: resources")
    return section


def check_resources(resources: Any, where: str = "resources") -> dict[str, Any]:
    """{num_cpus: number > 0, num_gpus: number >= 0 or 'auto'}, missing keys from OTHER_RESOURCES."""
    if not isinstance(resources, Mapping):
        raise ConfigError(f"{where} must be a mapping with num_cpus and num_gpus")
    unknown = sorted(set(resources) - set(OTHER_RESOURCES))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(OTHER_RESOURCES)}")
    resources = {**OTHER_RESOURCES, **resources}
    if not (_is_number(resources["num_cpus"]) and resources["num_cpus"] > 0):
        raise ConfigError(f"{where}: num_cpus must be a number > 0; got {resources['num_cpus']!r}")
    gpus = resources["num_gpus"]
    if not (gpus == "auto" or (_is_number(gpus) and gpus >= 0)):
        raise ConfigError(f"{where}: num_gpus must be a number >= 0 or 'auto'; got {gpus!r}")
    return resources


def _is_number(value: Any, integer: bool = False) -> bool:
    return isinstance(value, int if integer else (int, float)) and not isinstance(value, bool)


def _source_name(tasks: Iterable[str], seed: int) -> str:
    return f"source_{'+'.join(tasks)}_s{seed}"


def _run(name: str, kind: str, parameters: dict[str, Any], depends_on: Iterable[str] = (),
         tasks: Iterable[str] = (), omega: float | None = None, overrides: Mapping[str, Any] | None = None,
         resources: Mapping[str, Any] = OTHER_RESOURCES) -> RunSpec:
    """A run of `kind` whose notebook writes into the folder `name` (the report: the study folder)."""
    out = "." if kind == "report" else name
    parameters = {**parameters, "root" if kind == "report" else "out": out}
    if kind != "report":
        parameters["progress"] = False
        if overrides:
            parameters["overrides"] = dict(overrides)
    return RunSpec(name, kind, tuple(tasks), omega, "paper" if kind == "transfer" else None,
                   parameters.get("seed"), parameters.get("steps"), tuple(depends_on), NOTEBOOKS[kind],
                   parameters, out, dict(REPORT_RESOURCES if kind == "report" else resources))


def expand(grid: Mapping | str | Path, profile: str) -> list[RunSpec]:
    """The runs of a grid section in dependency order: sources, then per target and seed its baseline
    and transfers, then the report. Every run's config and notebook parameters are checked here."""
    section = load_grid(grid, profile)
    common = {"profile": profile}
    every = {"overrides": section.get("overrides"), "resources": section["resources"]}
    sources: dict[tuple[frozenset[str], int], RunSpec] = {}
    runs: list[RunSpec] = []
    seed = section["source_seed"]
    for target, sets in section["targets"].items():
        for tasks in sets:
            key = (frozenset(tasks), seed)
            if key not in sources:
                sources[key] = _run(_source_name(tasks, seed), "source",
                                    {**common, "tasks": list(tasks), "steps": section["source_steps"], "seed": seed},
                                    tasks=tasks, **every)
        for s in section["seeds"]:  # seed by seed: a study stopped part-way has comparable conditions
            if section["baseline"]:
                runs.append(_run(f"baseline_{target}_s{s}", "baseline",
                                 {**common, "tasks": [target], "steps": section["target_steps"], "seed": s},
                                 tasks=[target], **every))
            for tasks in sets:
                source = sources[(frozenset(tasks), seed)]
                runs += [_run(f"transfer_{target}_from_{'+'.join(source.tasks)}_w{omega:g}_s{s}", "transfer",
                              {**common, "source": source.out, "target": target, "omega": omega, "plan": "paper",
                               "steps": section["target_steps"], "seed": s},
                              depends_on=[source.name], tasks=[target], omega=omega, **every)
                         for omega in section["omegas"]]
    runs = list(sources.values()) + runs
    runs.append(_run("report", "report", section.get("report", {}), depends_on=[r.name for r in runs]))
    for run in runs:
        check_run(run)
    return runs


def omega_ablation(target: str, source_sets: list[list[str]] | None = None,
                   omegas: Iterable[float] = paper.OMEGAS, seeds: Iterable[int] = (0, 1, 2),
                   profile: str = "smoke", source_steps: int | None = None, target_steps: int | None = None,
                   report: Mapping[str, Any] | None = None) -> list[RunSpec]:
    """The runs of an omega sweep of one target: its source sets (default: the paper's 2, 3 and
    4-task sets), each omega and seed, the baseline; budgets default to the profile's steps."""
    if source_sets is None:
        if target not in paper.SOURCE_SETS:
            raise ConfigError(f"target: '{target}' has no paper source sets; allowed: {', '.join(paper.SOURCE_SETS)} "
                              f"or give source_sets")
        source_sets = paper.source_sets(target)
    steps = make_config(profile).steps
    section = {"targets": {target: source_sets}, "omegas": list(omegas), "seeds": list(seeds), "source_seed": 0,
               "source_steps": steps if source_steps is None else source_steps,
               "target_steps": steps if target_steps is None else target_steps, "baseline": True,
               "report": dict(report or {})}
    return expand({profile: section}, profile)


# ---------------------------------------------------------------- checks


@cache
def notebook_parameter_names(notebook: str) -> tuple[str, ...]:
    """The parameters that a notebook's `parameters` cell declares (papermill's inspection)."""
    import papermill

    return tuple(papermill.inspect_notebook(str(REPO / notebook)))


def check_run(run: RunSpec) -> None:
    """Refuse a run whose parameters its notebook does not take, or whose config is invalid."""
    if run.kind not in KINDS:
        raise ConfigError(f"{run.name}: kind '{run.kind}' is not allowed; allowed: {', '.join(KINDS)}")
    allowed = notebook_parameter_names(run.notebook)
    unknown = sorted(set(run.parameters) - set(allowed))
    if unknown:
        raise ConfigError(f"{run.name}: {run.notebook} takes no parameter(s) {', '.join(unknown)}; "
                          f"allowed: {', '.join(allowed)}")
    try:
        check_resources(run.resources)
        run_config(run)
    except ValueError as err:
        raise ConfigError(f"{run.name}: {err}") from None


def run_config(run: RunSpec) -> Config | None:
    """The config a run trains with, from its notebook parameters (None for the report, and for a
    notebook of one's own that is given no profile: it trains nothing of ftlkit's)."""
    p = run.parameters
    if "profile" not in p:
        return None
    overrides = dict(p.get("overrides") or {})
    if run.kind in ("source", "baseline"):
        return make_config(p["profile"], {**overrides, "tasks": p["tasks"], "steps": p["steps"], "seed": p["seed"]})
    if run.kind == "transfer":
        return make_config(p["profile"], {**overrides, "tasks": [p["target"]], "source": p["source"],
                                          "plan": p["plan"], "omega": p["omega"], "steps": p["steps"],
                                          "seed": p["seed"]})
    return None


def run_memory(run: RunSpec) -> int:
    """The bytes of memory a run needs (ftlkit.memory: its replay at the end and its model state); 0 where
    it trains nothing (run_config None)."""
    from ftlkit import memory

    cfg = run_config(run)
    return 0 if cfg is None else memory.run_bytes(cfg)


def check_parallel_memory(runs: Iterable[RunSpec], max_parallel: int) -> None:
    """Refuse a max_parallel whose largest runs, run at the same time, need more memory than this machine has free."""
    from ftlkit import memory

    needs = sorted(((run_memory(run), run.name) for run in runs), reverse=True)
    free = memory.available_bytes()
    need = sum(n for n, _ in needs[:max_parallel])
    if need > free:
        fits = max((k for k in range(len(needs) + 1) if sum(n for n, _ in needs[:k]) <= free), default=0)
        largest = ", ".join(f"{name} {memory.size_text(n)}" for n, name in needs[:max_parallel])
        advice = f"use --max-parallel {fits} or less" if fits else "even the largest run alone does not fit"
        raise ConfigError(f"max_parallel: {max_parallel} runs at a time need up to {memory.size_text(need)} of memory "
                          f"({largest}), more than the {memory.size_text(free)} available on this machine; {advice}")


def _type_name(annotation: Any) -> tuple[str, bool]:
    """(type name, whether None is allowed) of a parameter annotation: float, 'Optional[int]', ..."""
    text = annotation if isinstance(annotation, str) else annotation.__name__
    if text.startswith("Optional[") and text.endswith("]"):
        return text[len("Optional["):-1], True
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
    declared = namespace.get("__annotations__", {})
    unknown = sorted(n for n in set(namespace) - before if not n.startswith("_") and n not in declared)
    if unknown:
        raise ConfigError(f"unknown notebook parameter(s) {', '.join(unknown)}; allowed: {', '.join(declared)}")
    return SimpleNamespace(**{name: _parameter_value(name, namespace[name], annotation)
                              for name, annotation in declared.items()})


def project_profile(profile: str) -> str:
    """A run config: a name from params/ as given; a YAML file's path, relative to the project root
    like every notebook path, made absolute."""
    return str(project_path(profile)) if Path(profile).suffix in PROFILE_SUFFIXES else profile


# ---------------------------------------------------------------- execution


def is_complete(run: RunSpec, root: Path, runs: Mapping[str, RunSpec]) -> bool:
    """A run: its done marker exists. The report: report.html is newer than every dependency's marker."""
    if run.kind != "report":
        return runfolder.is_complete(root / run.out)
    html = root / "report.html"
    markers = [root / runs[d].out / runfolder.DONE_FILE for d in run.depends_on]
    return html.exists() and all(m.exists() and m.stat().st_mtime <= html.stat().st_mtime for m in markers)


def dependency_order(runs: Iterable[RunSpec]) -> list[RunSpec]:
    """The runs with every run after the runs it depends on; unknown names and cycles raise."""
    by_name: dict[str, RunSpec] = {}
    for run in runs:
        if run.name in by_name:
            raise ConfigError(f"runs: two runs are named '{run.name}'")
        by_name[run.name] = run
    order: list[RunSpec] = []
    state: dict[str, str] = {}

    def visit(run: RunSpec, path: tuple[str, ...]) -> None:
        if state.get(run.name) == "done":
            return
        if state.get(run.name) == "visiting":
            raise ConfigError(f"runs: dependency cycle {' -> '.join(path + (run.name,))}")
        state[run.name] = "visiting"
        for dep in run.depends_on:
            if dep not in by_name:
                raise ConfigError(f"{run.name}: depends on '{dep}', which is not in the study")
            visit(by_name[dep], path + (run.name,))
        state[run.name] = "done"
        order.append(run)

    for run in by_name.values():
        visit(run, ())
    return order


def notebook_arguments(run: RunSpec, root: Path) -> dict[str, Any]:
    """The run's notebook parameters, its paths (relative to the study folder) made absolute below root."""
    root = Path(root).resolve()
    return {name: str(root / value) if name in PATH_PARAMETERS else value for name, value in run.parameters.items()}


def papermill_command(run: RunSpec, root: Path) -> list[str]:
    """`python -m papermill` executing the run's notebook into its folder, the study folder as cwd."""
    return [sys.executable, "-m", "papermill", str(REPO / run.notebook), str(root / run.executed),
            "-y", yaml.safe_dump(notebook_arguments(run, root)), "--cwd", str(root), "-k", KERNEL,
            "--log-output", "--no-progress-bar"]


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
    a Ray retry while the first attempt still runs) executes already fails at once, untouched."""
    try:
        with exclusive_lock(root / f"{run.executed}.lock", f"{run.name}: its notebook {root / run.executed}"):
            return _attempts(run, root, retries)
    except RunLockedError as err:
        tqdm.write(str(err))
        return False


def _attempts(run: RunSpec, root: Path, retries: int) -> bool:
    """execute_run's attempts, with the notebook's lock held."""
    (root / run.out).mkdir(parents=True, exist_ok=True)
    log = root / run.log
    for attempt in range(1, retries + 2):
        with open(log, "a") as f:
            f.write(f"== {run.name}: attempt {attempt} of {retries + 1}, {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
            f.flush()
            ok = subprocess.run(papermill_command(run, root), stdout=f, stderr=subprocess.STDOUT).returncode == 0
            if ok and run.kind == "report":
                try:
                    render_html(root / run.executed)
                except Exception as err:  # noqa: BLE001 - any rendering failure fails the attempt, logged
                    f.write(f"rendering {run.executed} to HTML failed: {err!r}\n")
                    ok = False
        if ok:
            return True
    return False


def _tail(path: Path, lines: int = 15) -> str:
    return "\n".join(path.read_text(errors="replace").splitlines()[-lines:]) if path.exists() else ""


class _Progress:
    """Each run's outcome: a progress bar over the runs and a line per run that ran, failed or is blocked."""

    def __init__(self, order: list[RunSpec], root: Path, retries: int):
        self.root, self.retries, self.status = root, retries, {}
        self.bar = tqdm(total=len(order), unit="run", desc="study")
        self.on_done: Callable[[RunSpec], Any] | None = None  # called for each run that completes

    def finish(self, run: RunSpec, outcome: str, error: str = "") -> None:
        if outcome == "done" and run.kind != "report" and self.on_done is not None:
            self.on_done(run)
        self.status[run.name] = outcome
        self.bar.update(1)
        self.bar.set_postfix({k: sum(v == k for v in self.status.values()) for k in ("done", "skipped", "failed")})
        if outcome == "failed":
            tqdm.write(f"FAILED {run.name} after {self.retries + 1} attempt(s): folder {self.root / run.out}, "
                       f"log {self.root / run.log}\n{error or _tail(self.root / run.log)}")
        elif outcome == "blocked":
            failed = [d for d in run.depends_on if self.status.get(d) in ("failed", "blocked")]
            tqdm.write(f"BLOCKED {run.name}: it depends on {', '.join(failed)}")
        elif outcome == "done":
            tqdm.write(f"done {run.name}")

    def blocked(self, run: RunSpec) -> bool:
        """Whether a run it depends on failed or is blocked."""
        return any(self.status.get(d) in ("failed", "blocked") for d in run.depends_on)

    def ready(self, run: RunSpec) -> bool:
        """Whether every run it depends on is complete."""
        return all(self.status.get(d) in ("done", "skipped") for d in run.depends_on)


def run_study(runs: Iterable[RunSpec], root: str | Path, max_parallel: int | None = None, retries: int = 1,
              backend: str = "local", address: str | None = None,
              results: str | Path | None = None) -> dict[str, str]:
    """Execute runs in dependency order into root; returns each run's status.

    Statuses: 'skipped' (complete before), 'done', 'failed' (after 1 + retries attempts) and
    'blocked' (a run it depends on failed). Up to max_parallel runs at a time (local: default
    1; ray: default as many as the cluster's resources hold). address: a running Ray cluster
    (ray backend only); without it a local Ray instance is started and shut down at the end.

    results: a published study (ftlkit.publish). A run published there complete is skipped, a
    transfer whose source is published there starts from it, every run that completes is
    published there at once, and the report is made from that folder.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend: '{backend}' is not available; allowed: {', '.join(BACKENDS)}")
    if max_parallel is not None and max_parallel < 1:
        raise ConfigError(f"max_parallel: must be at least 1; got {max_parallel}")
    if retries < 0:
        raise ConfigError(f"retries: must be >= 0; got {retries}")
    if address is not None and backend != "ray":
        raise ConfigError("address: only the ray backend connects to a cluster (--backend ray)")
    order = dependency_order(runs)
    by_name = {r.name: r for r in order}
    root = Path(root).resolve()
    if backend == "local":
        check_parallel_memory([run for run in order if not is_complete(run, root, by_name)], max_parallel or 1)
    root.mkdir(parents=True, exist_ok=True)
    progress = _Progress(order, root, retries)
    if results is not None:
        results = Path(results).resolve()
        order = [_from_published(run, by_name, root, results) for run in order]
        progress.on_done = lambda run: publish.publish_run(root / run.out, results / run.out)
    report = [r for r in order if r.kind == "report" and results is not None]
    with progress.bar:
        pending = []
        for run in order:
            if is_complete(run, root, by_name) or (run.kind != "report" and results is not None
                                                   and publish.is_published(results / run.out)):
                progress.finish(run, "skipped")
            elif run not in report:
                pending.append(run)
        if pending and backend == "local":
            _run_local(pending, root, max_parallel or 1, retries, progress)
        elif pending:
            _run_ray(pending, root, max_parallel, retries, address, progress)
        for run in report:  # the published study's report, from the results folder alone
            if is_complete(run, results, by_name):
                progress.finish(run, "skipped")
            elif progress.blocked(run) or not progress.ready(run):
                progress.finish(run, "blocked")
            else:
                progress.finish(run, "done" if execute_run(run, results, retries) else "failed")
    return progress.status


def report_run(grid: Mapping | str | Path, profile: str) -> RunSpec:
    """The report run of a grid section alone (its parameters from the section's `report`)."""
    return _run("report", "report", load_grid(grid, profile).get("report", {}))


def _from_published(run: RunSpec, runs: Mapping[str, RunSpec], root: Path, results: Path) -> RunSpec:
    """A transfer whose source is complete only in the published study starts from the published source.
    (The report needs nothing: executed in the results folder, its root "." is that folder.)"""
    if run.kind != "transfer":
        return run
    source = runs[run.depends_on[0]]
    if runfolder.is_complete(root / source.out) or not publish.is_published(results / source.out):
        return run
    return dataclasses.replace(run, parameters={**run.parameters, "source": str(results / source.out)})


def _run_local(pending: list[RunSpec], root: Path, max_parallel: int, retries: int, progress: _Progress) -> None:
    """The pending runs (in dependency order) in a pool of max_parallel papermill processes."""
    running: dict[Future, RunSpec] = {}
    with ThreadPoolExecutor(max_parallel) as pool:
        while pending or running:
            for run in list(pending):
                if progress.blocked(run):
                    pending.remove(run)
                    progress.finish(run, "blocked")
                elif progress.ready(run) and len(running) < max_parallel:
                    pending.remove(run)
                    running[pool.submit(execute_run, run, root, retries)] = run
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                run = running.pop(future)
                progress.finish(run, "done" if future.result() else "failed")


# ---------------------------------------------------------------- the Ray backend


def _ray_task(run: RunSpec, root: Path, retries: int, *dependencies: str) -> str:
    """A run as a Ray task: Ray passes the outcomes of the runs it depends on once they are finished."""
    if any(outcome != "done" for outcome in dependencies):
        return "blocked"
    return "done" if execute_run(run, root, retries) else "failed"


def ray_options(resources: Mapping[str, Any], cluster: Mapping[str, float], memory: int = 0) -> dict[str, Any]:
    """The Ray task options of a run's resources and memory in bytes (run_memory; 0: none asked);
    num_gpus 'auto' is 1 where the cluster has a GPU."""
    gpus = resources["num_gpus"]
    if gpus == "auto":
        gpus = 1 if cluster.get("GPU", 0) > 0 else 0
    return {"num_cpus": resources["num_cpus"], "num_gpus": gpus, **({"memory": memory} if memory else {})}


def _ray_start(address: str | None, pending: list[RunSpec]) -> bool:
    """Connect to the cluster at address, or start a local instance; True if this call started Ray."""
    import ray

    if ray.is_initialized():
        return False
    if address is not None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
        ray.init(address=address, log_to_driver=False)
    else:  # every run must fit: a request above the node's CPUs would wait forever
        start_local_ray(max([os.cpu_count() or 1] + [r.resources["num_cpus"] for r in pending]))
    return True


def start_local_ray(num_cpus: int, **options: Any) -> None:
    """Start a Ray instance on this machine that listens on loopback (127.0.0.1) only: Ray has no
    authentication. No dashboard, no usage statistics; options go to ray.init."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
    before = os.environ.get(RAY_LOCAL_ONLY)
    os.environ[RAY_LOCAL_ONLY] = "0"
    import ray
    from ray._private import ray_constants

    cluster = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False  # the switch RAY_LOCAL_ONLY sets when Ray is imported after it
    try:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, **options)
    finally:  # a later ray.init(address=...) in this process connects to a cluster as usual
        ray_constants.ENABLE_RAY_CLUSTER = cluster
        if before is None:
            del os.environ[RAY_LOCAL_ONLY]
        else:
            os.environ[RAY_LOCAL_ONLY] = before
    node = ray.util.get_node_ip_address()
    if not ipaddress.ip_address(node).is_loopback:
        ray.shutdown()
        raise RuntimeError(f"the local Ray instance took the address {node}, not loopback: its servers would "
                           f"listen on the network (see docs/reliability.md)")


def _check_feasible(options: Mapping[str, dict[str, Any]]) -> None:
    """Refuse runs that no node of the cluster can hold (Ray would leave them waiting forever)."""
    import ray

    from ftlkit.memory import size_text

    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    for name, option in options.items():
        need = {"CPU": option["num_cpus"], "GPU": option["num_gpus"], "memory": option.get("memory", 0)}
        if not any(all(node.get(k, 0) >= v for k, v in need.items()) for node in nodes):
            raise ConfigError(f"{name}: asks for {need['CPU']} CPUs, {need['GPU']} GPUs and {size_text(need['memory'])} "
                              f"of memory, which no node of the Ray cluster has (set the grid's resources; the "
                              f"memory is the run's estimate, ftlkit.memory)")


def _run_ray(pending: list[RunSpec], root: Path, max_parallel: int | None, retries: int, address: str | None,
             progress: _Progress) -> None:
    """The pending runs as Ray tasks, each given the ObjectRefs of the runs it depends on.

    Without max_parallel every run is handed to Ray at once and Ray starts each when its
    dependencies are finished and its resources are free. With it, at most max_parallel runs are
    handed to Ray at a time, in dependency order, those whose dependencies are finished first.
    A Ray task is retried by Ray only when its worker or node dies (max_retries); a failed
    notebook is retried by execute_run, each attempt in the run's log.
    """
    import ray

    started = _ray_start(address, pending)
    try:
        cluster = ray.cluster_resources()
        options = {run.name: ray_options(run.resources, cluster, run_memory(run)) for run in pending}
        _check_feasible(options)
        task = ray.remote(_ray_task)
        rank = {run.name: i for i, run in enumerate(pending)}
        refs: dict[str, ray.ObjectRef] = {}
        running: dict[ray.ObjectRef, RunSpec] = {}
        while pending or running:
            while pending and (max_parallel is None or len(running) < max_parallel):
                run = _next_ray_run(pending, refs, progress)
                if run is None:
                    break
                pending.remove(run)
                if progress.blocked(run):
                    progress.finish(run, "blocked")
                    continue
                dependencies = [refs[d] for d in run.depends_on if d in refs]
                refs[run.name] = task.options(name=run.name, max_retries=retries, **options[run.name]).remote(
                    run, root, retries, *dependencies)
                running[refs[run.name]] = run
            if not running:
                continue
            finished, _ = ray.wait(list(running), num_returns=1)
            for ref in sorted(finished, key=lambda r: rank[running[r].name]):
                run = running.pop(ref)
                try:
                    progress.finish(run, ray.get(ref))
                except ray.exceptions.RayError as err:  # the task itself died, or a dependency's did
                    progress.finish(run, "blocked" if progress.blocked(run) else "failed", f"Ray: {err}")
    finally:
        if started:
            ray.shutdown()


def _next_ray_run(pending: list[RunSpec], refs: Mapping[str, Any], progress: _Progress) -> RunSpec | None:
    """The next run to hand to Ray: a blocked one, else the first whose dependencies are finished,
    else the first whose dependencies are all handed to Ray already (it waits there)."""
    for run in pending:
        if progress.blocked(run) or progress.ready(run):
            return run
    for run in pending:
        if all(d in refs or d in progress.status for d in run.depends_on):
            return run
    return None


# ---------------------------------------------------------------- describing a study


def missing(runs: Iterable[RunSpec], root: str | Path) -> list[str]:
    """The names of the runs (the report aside) whose folders below root are not complete."""
    runs = list(runs)
    by_name = {r.name: r for r in runs}
    return [r.name for r in runs if r.kind != "report" and not is_complete(r, Path(root), by_name)]


def collect(runs: Iterable[RunSpec], root: str | Path):
    """ftlkit.analysis.load_evals of root, restricted to the complete runs of this study."""
    from ftlkit.analysis import load_evals

    names = {r.name for r in runs}
    evals = load_evals(root)
    evals = evals[[Path(folder).name in names for folder in evals["run"]]].reset_index(drop=True)
    if evals.empty:
        raise ConfigError(f"root: none of the {len(names)} runs is complete below {root}")
    return evals


def hours_per_1e6_steps(profile: str, bench: str | Path | None = None) -> tuple[float | None, str]:
    """The projected hours per 1e6 environment steps of a run of `profile`, and where the figure is from:
    the JSON of `python -m ftlkit.bench --json FILE` (its hours_per_1e6_steps), else HOURS_PER_1E6_STEPS."""
    if bench is not None:
        path = Path(bench)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"bench: cannot read {path}: {err}") from None
        rate = data.get("hours_per_1e6_steps") if isinstance(data, dict) else None
        if not (_is_number(rate) and rate > 0):
            raise ConfigError(f"bench: {path} has no positive hours_per_1e6_steps; write it with "
                              f"python -m ftlkit.bench --profile {profile} --json FILE")
        note = f"measured: the benchmark {path}, profile {data.get('profile')} on {data.get('device', '?')}"
        if data.get("profile") != profile:
            note += f"; it measured profile {data.get('profile')}, not {profile}"
        return float(rate), note
    if profile in HOURS_PER_1E6_STEPS:
        return HOURS_PER_1E6_STEPS[profile], (f"assumed: no --bench FILE given, the constant table "
                                              f"study.HOURS_PER_1E6_STEPS; measure with python -m ftlkit.bench "
                                              f"--profile {profile} --json FILE")
    return None, f"no figure for profile {profile}: give --bench FILE (python -m ftlkit.bench --json FILE)"


def _rates(runs: Iterable[RunSpec], bench: str | Path | None) -> dict[str, tuple[float | None, str]]:
    profiles = dict.fromkeys(str(r.parameters["profile"]) for r in runs if r.kind != "report")
    return {profile: hours_per_1e6_steps(profile, bench) for profile in profiles}


def estimate(runs: Iterable[RunSpec], bench: str | Path | None = None) -> list[dict[str, Any]]:
    """Per kind: runs, environment steps, gradient updates (~ steps / train_every x train_steps) and
    hours (steps x the profile's hours per 1e6 environment steps; None where no figure is known)."""
    runs = list(runs)
    rates = _rates(runs, bench)
    rows: dict[str, dict[str, Any]] = {}
    for run in runs:
        if run.kind == "report":
            continue
        profile = str(run.parameters["profile"])
        cfg = make_config(profile, run.parameters.get("overrides") or {})
        row = rows.setdefault(run.kind, {"kind": run.kind, "runs": 0, "env_steps": 0, "updates": 0, "hours": 0.0})
        row["runs"] += 1
        row["env_steps"] += run.steps
        row["updates"] += run.steps // cfg.train_every * cfg.train_steps
        rate = rates[profile][0]
        row["hours"] = None if rate is None or row["hours"] is None else row["hours"] + run.steps / 1e6 * rate
    return list(rows.values())


def longest_chain(runs: Iterable[RunSpec]) -> int:
    """The most environment steps along a chain of dependencies (a source, then a transfer), the report aside."""
    chain: dict[str, int] = {}
    for run in dependency_order(runs):
        if run.kind != "report":
            chain[run.name] = run.steps + max((chain[d] for d in run.depends_on), default=0)
    return max(chain.values(), default=0)


def describe(runs: list[RunSpec], bench: str | Path | None = None, max_parallel: int | None = None) -> str:
    """The runs, their dependencies and the compute they need, as text (--dry-run)."""
    lines = [f"{len(runs)} runs:"]
    for run in runs:
        after = f"  after {', '.join(run.depends_on)}" if run.depends_on and run.kind != "report" else ""
        budget = f"  {run.steps:,} env steps" if run.steps else "  after every run"
        lines.append(f"  {run.kind:8s} {run.name}{budget}{after}")
    rates = _rates(runs, bench)
    lines.append("compute (updates ~ env steps / train_every x train_steps; run-hours = env steps x hours per 1e6):")
    for profile, (rate, source) in rates.items():
        lines.append(f"  profile {profile}: {'?' if rate is None else f'{rate:.3g}'} hours per 1e6 env steps ({source})")
    total = {"runs": 0, "env_steps": 0, "updates": 0, "hours": 0.0}
    for row in estimate(runs, bench):
        lines.append(f"  {row['kind']:8s} {row['runs']:4d} runs  {row['env_steps']:>14,} env steps  "
                     f"{row['updates']:>12,} updates  {_hours(row['hours'])}")
        total = {k: None if total[k] is None or row[k] is None else total[k] + row[k] for k in total}
    lines.append(f"  {'total':8s} {total['runs']:4d} runs  {total['env_steps']:>14,} env steps  "
                 f"{total['updates']:>12,} updates  {_hours(total['hours'])}")
    rate = next(iter(rates.values()))[0] if len(rates) == 1 else None
    if rate is not None:
        chain = longest_chain(runs) / 1e6 * rate
        lines.append(f"  the longest dependency chain: {chain:,.1f} hours, the least wall-clock time (every run "
                     f"with its own slot)")
        if max_parallel and total["hours"] is not None:
            least = max(chain, total["hours"] / max_parallel)
            lines.append(f"  with {max_parallel} runs at a time: at least {least:,.1f} hours ({least / 24:,.1f} days)")
    return "\n".join(lines + memory_lines(runs, max_parallel))


def memory_lines(runs: list[RunSpec], max_parallel: int | None = None) -> list[str]:
    """describe's memory section: the largest run of each kind, and the runs at a time against this machine."""
    from ftlkit import memory

    needs = {run.name: run_memory(run) for run in runs if run.kind != "report"}
    lines = ["memory (a run's replay at its end plus its model state, ftlkit.memory):"]
    for kind in dict.fromkeys(run.kind for run in runs if run.kind != "report"):
        largest = max((run for run in runs if run.kind == kind), key=lambda run: needs[run.name])
        replay = memory.replay_bytes(run_config(largest))
        lines.append(f"  {kind:8s} up to {memory.size_text(needs[largest.name])} a run (replay {memory.size_text(replay)}: "
                     f"{largest.name})")
    at_once = sum(sorted(needs.values(), reverse=True)[:max_parallel or 1])
    lines.append(f"  with {max_parallel or 1} run(s) at a time: up to {memory.size_text(at_once)}; this machine has "
                 f"{memory.size_text(memory.available_bytes())} available")
    return lines


def _hours(hours: float | None) -> str:
    if hours is None:
        return "? run-hours"
    return f"{hours:,.1f} run-hours" + (f" ({hours / 24:,.1f} days)" if hours >= 48 else "")


def runs_json(runs: Iterable[RunSpec]) -> list[dict[str, Any]]:
    """The runs as plain data (--json): every RunSpec field."""
    return [dataclasses.asdict(run) for run in runs]
