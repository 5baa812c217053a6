"""Studies: a grid of runs with dependencies, each run executed as its papermill notebook.

A grid section (params/grid.yaml, one per profile) gives each target task its source sets,
the omegas, the seeds and the budgets. `expand` turns it into runs:

    source    one multi-task run per distinct source set; a set shared by two targets (same
              tasks in any order, same seed and profile) is trained once
    baseline  one from-scratch run per target and seed
    transfer  one run per target, source set, omega and seed; depends on its source
    report    notebooks/04_report.ipynb over the whole study folder; depends on every run

`run_study` executes each run as its notebook (01_source for sources and baselines,
02_transfer for transfers, 04_report last) with the study folder as working directory:

    ROOT/<name>/          the run folder (ftlkit.runs), plus notebook.ipynb (executed) and log.txt
    ROOT/report.ipynb     the executed report, ROOT/report.html its rendering, ROOT/report.log
    ROOT/tables/, ROOT/figures/   the report's tables (CSV) and figures (PNG)

A run whose folder is complete (its `done` marker; for the report: report.html newer than
every run's marker) is skipped, a partial one resumes from its checkpoint, a failed one is
retried and reported with its folder and log; the runs that depend on it are blocked, the
others go on. Notebooks check their parameters with `notebook_parameters`.
"""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from functools import cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import yaml
from tqdm import tqdm

from ftlkit.config import make_config, read_yaml

REPO = Path(__file__).resolve().parent.parent
GRID = REPO / "params" / "grid.yaml"
NOTEBOOKS = {"source": "notebooks/01_source.ipynb", "baseline": "notebooks/01_source.ipynb",
             "transfer": "notebooks/02_transfer.ipynb", "report": "notebooks/04_report.ipynb"}
KINDS = tuple(NOTEBOOKS)
BACKENDS = ("local",)
PAPER_OMEGAS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
GRID_KEYS = ("targets", "omegas", "seeds", "source_seed", "source_steps", "target_steps", "baseline", "report")
KERNEL = "python3"  # the kernelspec of the interpreter that runs papermill (the venv's)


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
    parameters: dict[str, Any]   # its papermill parameters; paths are relative to the study folder
    out: str                     # the run folder, relative to the study folder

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
    grids = read_yaml(grid) if isinstance(grid, (str, Path)) else grid
    if profile not in grids:
        raise ValueError(f"profile: grid has no section '{profile}'; allowed: {', '.join(grids)}")
    section = dict(grids[profile])
    unknown = sorted(set(section) - set(GRID_KEYS))
    if unknown:
        raise ValueError(f"grid {profile}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
    missing = [k for k in GRID_KEYS if k not in section and k != "report"]
    if missing:
        raise ValueError(f"grid {profile}: missing key(s) {', '.join(missing)}")
    targets = section["targets"]
    if not isinstance(targets, Mapping) or not targets:
        raise ValueError(f"grid {profile}: targets must map each target task to a list of source sets")
    for target, sets in targets.items():
        if not isinstance(sets, list) or not all(isinstance(s, list) and len(s) > 1 for s in sets):
            raise ValueError(f"grid {profile}: targets.{target} must be a list of source sets of 2 or more tasks")
    checks = {"omegas": ("numbers in [0, 1]", lambda v: _is_number(v) and 0 <= v <= 1),
              "seeds": ("integers >= 0", lambda v: _is_number(v, integer=True) and v >= 0)}
    for key, (what, ok) in checks.items():
        values = section[key]
        if not isinstance(values, list) or not values or not all(ok(v) for v in values):
            raise ValueError(f"grid {profile}: {key} must be a non-empty list of {what}; got {values!r}")
    if not isinstance(section["baseline"], bool):
        raise ValueError(f"grid {profile}: baseline must be true or false")
    return section


def _is_number(value: Any, integer: bool = False) -> bool:
    return isinstance(value, int if integer else (int, float)) and not isinstance(value, bool)


def _source_name(tasks: Iterable[str], seed: int) -> str:
    return f"source_{'+'.join(tasks)}_s{seed}"


def _run(name: str, kind: str, parameters: dict[str, Any], depends_on: Iterable[str] = (),
         tasks: Iterable[str] = (), omega: float | None = None) -> RunSpec:
    """A run of `kind` whose notebook writes into the folder `name` (the report: the study folder)."""
    out = "." if kind == "report" else name
    parameters = {**parameters, "root" if kind == "report" else "out": out}
    if kind != "report":
        parameters["progress"] = False
    return RunSpec(name, kind, tuple(tasks), omega, "paper" if kind == "transfer" else None,
                   parameters.get("seed"), parameters.get("steps"), tuple(depends_on), NOTEBOOKS[kind],
                   parameters, out)


def expand(grid: Mapping | str | Path, profile: str) -> list[RunSpec]:
    """The runs of a grid section in dependency order: sources, then per target its baselines and
    transfers, then the report. Every run's config and notebook parameters are checked here."""
    section = load_grid(grid, profile)
    common = {"profile": profile}
    sources: dict[tuple[frozenset[str], int], RunSpec] = {}
    runs: list[RunSpec] = []
    seed = section["source_seed"]
    for target, sets in section["targets"].items():
        for tasks in sets:
            key = (frozenset(tasks), seed)
            if key not in sources:
                sources[key] = _run(_source_name(tasks, seed), "source",
                                    {**common, "tasks": list(tasks), "steps": section["source_steps"], "seed": seed},
                                    tasks=tasks)
        if section["baseline"]:
            runs += [_run(f"baseline_{target}_s{s}", "baseline",
                          {**common, "tasks": [target], "steps": section["target_steps"], "seed": s}, tasks=[target])
                     for s in section["seeds"]]
        for tasks in sets:
            source = sources[(frozenset(tasks), seed)]
            runs += [_run(f"transfer_{target}_from_{'+'.join(source.tasks)}_w{omega:g}_s{s}", "transfer",
                          {**common, "source": source.out, "target": target, "omega": omega, "plan": "paper",
                           "steps": section["target_steps"], "seed": s},
                          depends_on=[source.name], tasks=[target], omega=omega)
                     for omega in section["omegas"] for s in section["seeds"]]
    runs = list(sources.values()) + runs
    runs.append(_run("report", "report", section.get("report", {}), depends_on=[r.name for r in runs]))
    for run in runs:
        check_run(run)
    return runs


def omega_ablation(target: str, source_sets: list[list[str]] | None = None,
                   omegas: Iterable[float] = PAPER_OMEGAS, seeds: Iterable[int] = (0, 1, 2),
                   profile: str = "smoke", source_steps: int | None = None, target_steps: int | None = None,
                   report: Mapping[str, Any] | None = None) -> list[RunSpec]:
    """The runs of an omega sweep of one target: its source sets (default: the paper's 2, 3 and
    4-task sets), each omega and seed, the baseline; budgets default to the profile's steps."""
    from ftlkit.analysis import PAPER_SOURCE_SETS

    if source_sets is None:
        if target not in PAPER_SOURCE_SETS:
            raise ValueError(f"target: '{target}' has no paper source sets; allowed: {', '.join(PAPER_SOURCE_SETS)} "
                             f"or give source_sets")
        source_sets = [list(PAPER_SOURCE_SETS[target][:n]) for n in (2, 3, 4)]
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
        raise ValueError(f"{run.name}: kind '{run.kind}' is not allowed; allowed: {', '.join(KINDS)}")
    allowed = notebook_parameter_names(run.notebook)
    unknown = sorted(set(run.parameters) - set(allowed))
    if unknown:
        raise ValueError(f"{run.name}: {run.notebook} takes no parameter(s) {', '.join(unknown)}; "
                         f"allowed: {', '.join(allowed)}")
    p = run.parameters
    try:
        if run.kind in ("source", "baseline"):
            make_config(p["profile"], {"tasks": p["tasks"], "steps": p["steps"], "seed": p["seed"]})
        elif run.kind == "transfer":
            make_config(p["profile"], {"tasks": [p["target"]], "source": p["source"], "plan": p["plan"],
                                       "omega": p["omega"], "steps": p["steps"], "seed": p["seed"]})
    except ValueError as err:
        raise ValueError(f"{run.name}: {err}") from None


def _type_name(annotation: Any) -> tuple[str, bool]:
    """(type name, whether None is allowed) of a parameter annotation: float, 'Optional[int]', ..."""
    text = annotation if isinstance(annotation, str) else annotation.__name__
    if text.startswith("Optional[") and text.endswith("]"):
        return text[len("Optional["):-1], True
    return text, False


def _parameter_value(name: str, value: Any, annotation: Any) -> Any:
    """A papermill value converted to the declared type (YAML text for lists and dicts), or ValueError."""
    kind, optional = _type_name(annotation)
    if value is None:
        if optional:
            return None
        raise ValueError(f"{name}: a value is required (a {kind})")
    if kind in ("list", "dict") and isinstance(value, str):
        value = yaml.safe_load(value)  # -p overrides '{"batch_size": 16}', -p tasks '[hopper, ant]'
        if kind == "list" and isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]  # -p tasks hopper,ant
    if kind == "int" and isinstance(value, float) and value.is_integer():
        value = int(value)  # -p steps 2e6
    if kind == "float" and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    expected = {"int": int, "float": float, "str": str, "bool": bool, "list": (list, tuple), "dict": dict}[kind]
    if not isinstance(value, expected) or (kind == "int" and isinstance(value, bool)):
        raise ValueError(f"{name}: expected {'None or ' if optional else ''}a {kind}; got {value!r}")
    return list(value) if kind == "list" else value


def notebook_parameters(namespace: dict[str, Any], before: set[str]) -> SimpleNamespace:
    """A notebook's parameters after papermill's injection, checked; raises ValueError naming the parameter.

    The `parameters` cell declares each parameter with a type annotation (`omega: float = 0.2`);
    papermill injects the given values as plain assignments after it, also for names the
    notebook does not declare (it only warns). `before` is set(globals()) from the cell before
    the parameters cell: every new public name must be a declared parameter.
    """
    declared = namespace.get("__annotations__", {})
    unknown = sorted(n for n in set(namespace) - before if not n.startswith("_") and n not in declared)
    if unknown:
        raise ValueError(f"unknown notebook parameter(s) {', '.join(unknown)}; allowed: {', '.join(declared)}")
    return SimpleNamespace(**{name: _parameter_value(name, namespace[name], annotation)
                              for name, annotation in declared.items()})


# ---------------------------------------------------------------- execution


def is_complete(run: RunSpec, root: Path, runs: Mapping[str, RunSpec]) -> bool:
    """A run: its done marker exists. The report: report.html is newer than every dependency's marker."""
    if run.kind != "report":
        return (root / run.out / "done").exists()
    html = root / "report.html"
    markers = [root / runs[d].out / "done" for d in run.depends_on]
    return html.exists() and all(m.exists() and m.stat().st_mtime <= html.stat().st_mtime for m in markers)


def dependency_order(runs: Iterable[RunSpec]) -> list[RunSpec]:
    """The runs with every run after the runs it depends on; unknown names and cycles raise."""
    by_name: dict[str, RunSpec] = {}
    for run in runs:
        if run.name in by_name:
            raise ValueError(f"runs: two runs are named '{run.name}'")
        by_name[run.name] = run
    order: list[RunSpec] = []
    state: dict[str, str] = {}

    def visit(run: RunSpec, path: tuple[str, ...]) -> None:
        if state.get(run.name) == "done":
            return
        if state.get(run.name) == "visiting":
            raise ValueError(f"runs: dependency cycle {' -> '.join(path + (run.name,))}")
        state[run.name] = "visiting"
        for dep in run.depends_on:
            if dep not in by_name:
                raise ValueError(f"{run.name}: depends on '{dep}', which is not in the study")
            visit(by_name[dep], path + (run.name,))
        state[run.name] = "done"
        order.append(run)

    for run in by_name.values():
        visit(run, ())
    return order


def papermill_command(run: RunSpec, root: Path) -> list[str]:
    """`python -m papermill` executing the run's notebook into its folder, the study folder as cwd."""
    return [sys.executable, "-m", "papermill", str(REPO / run.notebook), str(root / run.executed),
            "-y", yaml.safe_dump(run.parameters), "--cwd", str(root), "-k", KERNEL,
            "--log-output", "--no-progress-bar"]


def render_html(executed: Path) -> Path:
    """The executed notebook as HTML next to it, code cells hidden, figures embedded."""
    from nbconvert import HTMLExporter

    body, _ = HTMLExporter(exclude_input=True).from_filename(str(executed))
    html = executed.with_suffix(".html")
    html.write_text(body, encoding="utf-8")
    return html


def execute_run(run: RunSpec, root: Path, retries: int = 1) -> bool:
    """Execute one run (1 + retries attempts), appending to its log; the report is rendered to HTML."""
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


def run_study(runs: Iterable[RunSpec], root: str | Path, max_parallel: int = 1, retries: int = 1,
              backend: str = "local") -> dict[str, str]:
    """Execute runs in dependency order into root; returns each run's status.

    Statuses: 'skipped' (complete before), 'done', 'failed' (after 1 + retries attempts) and
    'blocked' (a run it depends on failed). Up to max_parallel runs at a time.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend: '{backend}' is not available; allowed: {', '.join(BACKENDS)}")
    if max_parallel < 1:
        raise ValueError(f"max_parallel: must be at least 1; got {max_parallel}")
    if retries < 0:
        raise ValueError(f"retries: must be >= 0; got {retries}")
    order = dependency_order(runs)
    by_name = {r.name: r for r in order}
    root = Path(root).resolve()
    root.mkdir(parents=True, exist_ok=True)
    status: dict[str, str] = {}
    running: dict[Future, RunSpec] = {}
    with ThreadPoolExecutor(max_parallel) as pool, tqdm(total=len(order), unit="run", desc="study") as bar:
        def finish(run: RunSpec, outcome: str) -> None:
            status[run.name] = outcome
            bar.update(1)
            bar.set_postfix({k: sum(v == k for v in status.values()) for k in ("done", "skipped", "failed")})
            if outcome == "failed":
                tqdm.write(f"FAILED {run.name} after {retries + 1} attempt(s): folder {root / run.out}, "
                           f"log {root / run.log}\n{_tail(root / run.log)}")
            elif outcome == "blocked":
                failed = [d for d in run.depends_on if status.get(d) in ("failed", "blocked")]
                tqdm.write(f"BLOCKED {run.name}: it depends on {', '.join(failed)}")
            elif outcome == "done":
                tqdm.write(f"done {run.name}")

        while len(status) < len(order):
            started = {r.name for r in running.values()}
            for run in order:
                if run.name in status or run.name in started:
                    continue
                deps = [status.get(d) for d in run.depends_on]
                if is_complete(run, root, by_name):
                    finish(run, "skipped")
                elif any(s in ("failed", "blocked") for s in deps):
                    finish(run, "blocked")
                elif all(s in ("done", "skipped") for s in deps) and len(running) < max_parallel:
                    running[pool.submit(execute_run, run, root, retries)] = run
            if running:
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    run = running.pop(future)
                    finish(run, "done" if future.result() else "failed")
    return status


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
        raise ValueError(f"root: none of the {len(names)} runs is complete below {root}")
    return evals


def estimate(runs: Iterable[RunSpec]) -> list[dict[str, Any]]:
    """Per kind: runs, environment steps and gradient updates (~ steps / train_every x train_steps)."""
    rows: dict[str, dict[str, Any]] = {}
    for run in runs:
        if run.kind == "report":
            continue
        cfg = make_config(run.parameters["profile"])
        row = rows.setdefault(run.kind, {"kind": run.kind, "runs": 0, "env_steps": 0, "updates": 0})
        row["runs"] += 1
        row["env_steps"] += run.steps
        row["updates"] += run.steps // cfg.train_every * cfg.train_steps
    return list(rows.values())


def describe(runs: list[RunSpec]) -> str:
    """The runs, their dependencies and the compute they need, as text (--dry-run)."""
    lines = [f"{len(runs)} runs:"]
    for run in runs:
        after = f"  after {', '.join(run.depends_on)}" if run.depends_on and run.kind != "report" else ""
        budget = f"  {run.steps:,} env steps" if run.steps else "  after every run"
        lines.append(f"  {run.kind:8s} {run.name}{budget}{after}")
    lines.append("compute (updates ~ env steps / train_every x train_steps):")
    total = {"env_steps": 0, "updates": 0}
    for row in estimate(runs):
        lines.append(f"  {row['kind']:8s} {row['runs']:4d} runs  {row['env_steps']:>14,} env steps  "
                     f"{row['updates']:>12,} updates")
        total = {k: total[k] + row[k] for k in total}
    lines.append(f"  {'total':8s} {'':9s}  {total['env_steps']:>14,} env steps  {total['updates']:>12,} updates")
    return "\n".join(lines)


def runs_json(runs: Iterable[RunSpec]) -> list[dict[str, Any]]:
    """The runs as plain data (--json): every RunSpec field."""
    return [dataclasses.asdict(run) for run in runs]
