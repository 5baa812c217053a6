"""Publishing a study: the light files of its complete runs copied into a results folder that the
repository keeps (results/<profile>/), so that a study outlives the machine that ran it.

    results/<profile>/<run>/   params.yaml, eval.csv, train.csv, sessions.csv, done; transfer.csv
                               for a transfer; notebook.ipynb when under NOTEBOOK_LIMIT; a source's
                               weights.pt (the agent's weights only, under WEIGHTS_LIMIT), from
                               which later transfers start on another machine
    results/<profile>/report.html, tables/, figures/   the report, rendered from this folder alone

Never published: the replay (episodes/), checkpoints and optimiser states, init.pt, transferred.pt.
The study runner treats a published complete run as complete (ftlkit.study.run_study).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from ftlkit.errors import ConfigError
from ftlkit.files import atomic_write_bytes
from ftlkit.runfolder import (DONE_FILE, EVAL_FILE, PARAMS_FILE, SESSIONS_FILE, TRAIN_FILE, TRANSFER_FILE,
                              WEIGHTS_FILE, is_complete, read_params)

LIGHT_FILES = (PARAMS_FILE, EVAL_FILE, TRAIN_FILE, TRANSFER_FILE, SESSIONS_FILE)
NOTEBOOK_LIMIT = 2 * 2**20   # bytes: an executed run notebook is published below this size
WEIGHTS_LIMIT = 20 * 2**20   # bytes: a source's weights are published below this size


def is_published(folder: str | Path) -> bool:
    """A complete published run: its done marker beside its params.yaml."""
    return is_complete(folder) and (Path(folder) / PARAMS_FILE).exists()


def publish_run(run_dir: str | Path, dest: str | Path) -> Path:
    """Copy a complete run's light files (and a source's weights) into dest; the done marker last."""
    from ftlkit.runs import RunDir  # torch: only where a run is published

    run, dest = RunDir(run_dir), Path(dest)
    if not run.complete:
        raise ConfigError(f"run: {run.path} is not complete (no 'done' marker); only complete runs are published")
    dest.mkdir(parents=True, exist_ok=True)
    (dest / DONE_FILE).unlink(missing_ok=True)  # an interrupted publish leaves no complete-looking folder
    for name in LIGHT_FILES:
        if (run.path / name).exists():
            shutil.copyfile(run.path / name, dest / name)
    notebook = run.path / "notebook.ipynb"
    if notebook.exists() and notebook.stat().st_size < NOTEBOOK_LIMIT:
        shutil.copyfile(notebook, dest / notebook.name)
    if read_params(run.path)["kind"] == "source":
        _publish_weights(run, dest / WEIGHTS_FILE)
    atomic_write_bytes(dest / DONE_FILE, b"")
    return dest


def _publish_weights(run, path: Path) -> None:
    import io

    import torch

    buffer = io.BytesIO()
    torch.save(run.load_checkpoint()["agent"], buffer)
    if buffer.tell() >= WEIGHTS_LIMIT:
        raise ConfigError(f"run: the weights of {run.path} take {buffer.tell() / 2**20:.1f} MB, over the "
                          f"{WEIGHTS_LIMIT / 2**20:.0f} MB that a published source may take")
    atomic_write_bytes(path, buffer.getvalue())


def publish_study(study_dir: str | Path, results: str | Path) -> list[str]:
    """Publish every complete run folder directly below study_dir that results lacks; their names."""
    study_dir, results = Path(study_dir), Path(results)
    if not study_dir.is_dir():
        raise ConfigError(f"study: {study_dir} is not a folder")
    done = []
    for run in sorted(p for p in study_dir.iterdir() if is_complete(p)):
        if not is_published(results / run.name):
            publish_run(run, results / run.name)
            done.append(run.name)
    return done
