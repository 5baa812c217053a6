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
              `resources`; memory: its estimate, ftlkit.training.memory); a task receives the ObjectRefs of
              the runs it depends on, so Ray starts it once they are finished. Connects to a
              running cluster (address) or starts a local instance that listens on loopback only. On several
              machines the study folder must be on a
              filesystem that every node shares, and ftlkit installed at the same path on each.

    ROOT/<name>/          the run folder (ftlkit.training.run_files), plus notebook.ipynb (executed) and log.txt
    ROOT/report.ipynb     the executed report, ROOT/report.html its rendering, ROOT/report.log
    ROOT/tables/, ROOT/figures/   the report's tables (CSV) and figures (PNG)

A run whose folder is complete (its `done` marker; for the report: report.html newer than
every run's marker) is skipped, a partial one resumes from its checkpoint, a failed one is
retried and reported with its folder and log; the runs that depend on it are blocked, the
others go on. Notebooks check their parameters with `notebook_parameters`.

`describe` (--dry-run) adds the compute: environment steps, gradient updates and hours, from the
hours per 1e6 environment steps that `python -m ftlkit.investigations.bench --json FILE` projects, or else
from the constant table HOURS_PER_1E6_STEPS, and the memory (ftlkit.training.memory); it imports
neither torch nor pybullet.

The package along the pipeline: grid (load_grid, expand; gridtable: docs/studies.md's table),
spec (RunSpec, one run's checks), parameters (a notebook's parameters), execute (one run through
papermill), papermill_engine (papermill with the notebook's kernel on Unix sockets rather than TCP
ports that another process could take first), runner (run_study, the local pool), ray_backend,
estimates (describe, estimate), gate (a source's learning gate), publish (a study's light files into
results/), reproduce (a run trained again from its params.yaml). The names of grid, spec,
parameters, execute, runner, ray_backend and estimates are importable from ftlkit.study itself
(papermill_engine imports papermill, seconds). The notebooks use ftlkit.notebook instead.
"""

from ftlkit.paths import REPO
from ftlkit.study.estimates import (
    HOURS_PER_1E6_STEPS,
    collect,
    describe,
    estimate,
    hours_per_1e6_steps,
    longest_chain,
    memory_lines,
    missing,
    run_hours,
    runs_json,
)
from ftlkit.study.execute import KERNEL, execute_run, is_up_to_date, notebook_arguments, papermill_command, render_html
from ftlkit.study.grid import (
    DEFAULT_RESOURCES,
    GRID,
    GRID_KEYS,
    OPTIONAL_GRID_KEYS,
    expand,
    grid_with,
    load_grid,
    omega_ablation,
    report_run,
)
from ftlkit.study.parameters import (
    SMOKE_SOURCE,
    next_step,
    notebook_parameters,
    notebook_source,
    one_line_faults,
    project_profile,
    source_run_folder,
    transfer_run_folder,
)
from ftlkit.study.ray_backend import RAY_LOCAL_ONLY, ray_options, start_local_ray
from ftlkit.study.runner import BACKENDS, check_parallel_memory, run_study
from ftlkit.study.spec import (
    KINDS,
    NOTEBOOKS,
    OTHER_RESOURCES,
    PATH_PARAMETERS,
    REPORT_RESOURCES,
    RunSpec,
    check_resources,
    check_run,
    dependency_order,
    notebook_parameter_names,
    planned_config,
    run_memory,
)

__all__ = [
    "HOURS_PER_1E6_STEPS",
    "collect",
    "describe",
    "estimate",
    "hours_per_1e6_steps",
    "longest_chain",
    "memory_lines",
    "missing",
    "run_hours",
    "runs_json",
    "KERNEL",
    "execute_run",
    "is_up_to_date",
    "notebook_arguments",
    "papermill_command",
    "render_html",
    "DEFAULT_RESOURCES",
    "GRID",
    "GRID_KEYS",
    "OPTIONAL_GRID_KEYS",
    "expand",
    "load_grid",
    "grid_with",
    "omega_ablation",
    "report_run",
    "SMOKE_SOURCE",
    "next_step",
    "notebook_parameters",
    "notebook_source",
    "one_line_faults",
    "project_profile",
    "source_run_folder",
    "transfer_run_folder",
    "RAY_LOCAL_ONLY",
    "ray_options",
    "start_local_ray",
    "BACKENDS",
    "check_parallel_memory",
    "run_study",
    "KINDS",
    "NOTEBOOKS",
    "OTHER_RESOURCES",
    "PATH_PARAMETERS",
    "REPORT_RESOURCES",
    "RunSpec",
    "check_resources",
    "check_run",
    "dependency_order",
    "notebook_parameter_names",
    "planned_config",
    "run_memory",
    "REPO",
]  # the names above, this package's public interface
