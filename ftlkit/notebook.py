"""The notebooks' public API: what notebooks/01-04 call, and, with ftlkit.analysis (the report's tables and
figures), all that they import from ftlkit. A notebook never reaches into the study's executor or the
training loop itself: it calls these (tests/test_notebooks.py checks every notebook's imports and names).

    parameters(globals(), before)        the notebook's parameters after papermill's injection, checked
    source_run_folder(tasks, seed)       01_source's default run folder
    next_step(run, tasks)                01_source's last line: how 02_transfer takes the run
    source_folder(source)                02_transfer's source run folder, or the command that makes it
    transfer_run_folder(...)             02_transfer's default run folder
    train_run, transfer_run              the two kinds of run (ftlkit.training.experiment)
    omega_ablation(...)                  03_omega_ablation's runs, a study (ftlkit.study.grid)
    describe(runs), missing(runs, root), collect(runs, root)   its compute, its incomplete runs, its evaluations
    run_study(runs, root, max_parallel)  its runs executed (ftlkit.study.runner)
    report_videos, rebuilt_step0, CONTEXT   04_report's videos (ftlkit.training.video)
    repo_relative(path)                  a folder as published files name it

The names that import torch (train_run, transfer_run and the videos') and run_study are imported when first
used, so that a notebook that only reads runs starts without torch.
"""

from __future__ import annotations

import importlib
from typing import Any

from ftlkit.paths import repo_relative
from ftlkit.study.estimates import collect, describe, missing
from ftlkit.study.grid import omega_ablation
from ftlkit.study.parameters import next_step, source_run_folder, transfer_run_folder
from ftlkit.study.parameters import notebook_parameters as parameters
from ftlkit.study.parameters import notebook_source as source_folder

_LAZY = {
    "train_run": "ftlkit.training.experiment",
    "transfer_run": "ftlkit.training.experiment",
    "run_study": "ftlkit.study.runner",
    "report_videos": "ftlkit.training.video",
    "rebuilt_step0": "ftlkit.training.video",
    "CONTEXT": "ftlkit.training.video",
}

__all__ = [
    "parameters", "source_run_folder", "next_step", "source_folder", "transfer_run_folder", "omega_ablation",
    "describe", "missing", "collect", "repo_relative", *_LAZY,
]  # fmt: skip


def __getattr__(name: str) -> Any:
    """The names of _LAZY, imported from their module on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
