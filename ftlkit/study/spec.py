"""A run of a study (RunSpec): its notebook, parameters and resources, the checks of one run, the dependency order."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from functools import cache
from typing import Any, TypeGuard

from ftlkit.config import Config, run_config
from ftlkit.errors import ConfigError
from ftlkit.paths import REPO
from ftlkit.training import memory
from ftlkit.training.run_files import LOG_FILE, NOTEBOOK_FILE

NOTEBOOKS = {
    "source": "notebooks/01_source.ipynb",
    "baseline": "notebooks/01_source.ipynb",
    "transfer": "notebooks/02_transfer.ipynb",
    "report": "notebooks/04_report.ipynb",
}
KINDS = tuple(NOTEBOOKS)
OTHER_RESOURCES = {"num_cpus": 1, "num_gpus": 0}
REPORT_RESOURCES = {"num_cpus": 1, "num_gpus": 0}
# The notebook parameters that are paths (declared `name: "path"`): relative to the study folder in
# a RunSpec; a notebook resolves a relative one against the project root (paths.project_path).
PATH_PARAMETERS = ("out", "source", "root")


@dataclasses.dataclass(frozen=True)
class RunSpec:
    name: str  # unique in a study; also the run folder's name
    kind: str  # source | baseline | transfer | report
    tasks: tuple[str, ...]  # trained tasks: the source set, or the one target
    omega: float | None  # transfer runs only
    plan: str | None  # transfer runs only
    seed: int | None
    steps: int | None  # budget in environment steps
    depends_on: tuple[str, ...]  # names of runs that must be complete first
    notebook: str  # the notebook that executes the run (relative to the repo)
    parameters: dict[str, Any]  # its papermill parameters; paths (PATH_PARAMETERS) relative to the study folder
    out: str  # the run folder, relative to the study folder
    resources: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(OTHER_RESOURCES))
    # what the run asks of Ray: num_cpus, num_gpus (a number, or 'auto')
    gate: dict[str, Any] | None = None  # a source's gate (ftlkit.study.gate): its transfers wait for it to pass

    @property
    def executed(self) -> str:
        """The executed notebook, relative to the study folder."""
        return "report.ipynb" if self.kind == "report" else f"{self.out}/{NOTEBOOK_FILE}"

    @property
    def budget(self) -> int:
        """steps, for a run that trains (the report has none)."""
        if self.steps is None:
            raise ConfigError(f"{self.name}: a {self.kind} run has no steps")
        return self.steps

    @property
    def log(self) -> str:
        """Papermill's log (all attempts), relative to the study folder."""
        return "report.log" if self.kind == "report" else f"{self.out}/{LOG_FILE}"


def check_resources(resources: Any, where: str = "resources") -> dict[str, Any]:
    """{num_cpus: number > 0, num_gpus: number >= 0 or 'auto'}, missing keys from OTHER_RESOURCES."""
    if not isinstance(resources, Mapping):
        raise ConfigError(f"{where} must be a mapping with num_cpus and num_gpus")
    unknown = sorted(set(resources) - set(OTHER_RESOURCES))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(OTHER_RESOURCES)}")
    resources = {**OTHER_RESOURCES, **resources}
    if not (is_number(resources["num_cpus"]) and resources["num_cpus"] > 0):
        raise ConfigError(f"{where}: num_cpus must be a number > 0; got {resources['num_cpus']!r}")
    gpus = resources["num_gpus"]
    if not (gpus == "auto" or (is_number(gpus) and gpus >= 0)):
        raise ConfigError(f"{where}: num_gpus must be a number >= 0 or 'auto'; got {gpus!r}")
    return resources


def is_number(value: Any, integer: bool = False) -> TypeGuard[float]:
    return isinstance(value, int if integer else (int, float)) and not isinstance(value, bool)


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
        raise ConfigError(
            f"{run.name}: {run.notebook} takes no parameter(s) {', '.join(unknown)}; allowed: {', '.join(allowed)}"
        )
    try:
        check_resources(run.resources)
        planned_config(run)
    except ValueError as err:
        raise ConfigError(f"{run.name}: {err}") from None


def planned_config(run: RunSpec) -> Config | None:
    """The config a planned run trains with (ftlkit.config.run_config), from its notebook parameters (None for the
    report, and for a
    notebook of one's own that is given no profile: it trains nothing of ftlkit's)."""
    p = run.parameters
    if "profile" not in p:
        return None
    overrides = {**(p.get("overrides") or {}), "steps": p["steps"]}
    if run.kind in ("source", "baseline"):
        return run_config(p["profile"], p["tasks"], p["seed"], overrides)
    if run.kind == "transfer":
        return run_config(p["profile"], [p["target"]], p["seed"], overrides, p["source"], p["plan"], p["omega"])
    return None


def run_memory(run: RunSpec) -> int:
    """The bytes of memory a run needs (ftlkit.training.memory: its replay at the end and its model state); 0 where
    it trains nothing (planned_config None)."""
    cfg = planned_config(run)
    return 0 if cfg is None else memory.run_bytes(cfg)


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
        if state.get(run.name) == "visited":
            return
        if state.get(run.name) == "visiting":
            raise ConfigError(f"runs: dependency cycle {' -> '.join(path + (run.name,))}")
        state[run.name] = "visiting"
        for dep in run.depends_on:
            if dep not in by_name:
                raise ConfigError(f"{run.name}: depends on '{dep}', which is not in the study")
            visit(by_name[dep], path + (run.name,))
        state[run.name] = "visited"
        order.append(run)

    for run in by_name.values():
        visit(run, ())
    return order
