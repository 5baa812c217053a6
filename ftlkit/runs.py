"""The run folder's one writer (RunDir): its params, logs, checkpoints, lock and done marker.

What the folder holds, and the names and columns its readers rely on: ftlkit.runfolder.
"""
from __future__ import annotations

import contextlib
import csv
import io
import os
import pickle
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
import yaml

from ftlkit.errors import ConfigError, CorruptFileError, DiskFullError, RunWarning
from ftlkit.config import Config
from ftlkit.files import atomic_write_bytes, disk_full
from ftlkit.locks import exclusive_lock
from ftlkit import runfolder
from ftlkit.runfolder import params_config, read_params


def safe_load(path: Path) -> Any:
    """torch.load with weights_only=True; a file that would run code on load is refused, and one that
    is not a whole checkpoint (truncated, overwritten) is a CorruptFileError that names it."""
    if not zipfile.is_zipfile(path):  # a torch checkpoint is a zip archive, its directory at the end
        raise CorruptFileError(f"{path}: corrupt checkpoint, not a whole torch archive (truncated?)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ConfigError(f"{path}: refused to load, it holds objects other than tensors and plain data "
                          f"(loading it would run code): {err}") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile) as err:
        raise CorruptFileError(f"{path}: corrupt checkpoint, it cannot be read ({err})") from None


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.params_file = self.path / runfolder.PARAMS_FILE
        self.eval_file = self.path / runfolder.EVAL_FILE
        self.train_file = self.path / runfolder.TRAIN_FILE
        self.checkpoint_file = self.path / runfolder.CHECKPOINT_FILE
        self.weights_file = self.path / runfolder.WEIGHTS_FILE  # a published source's weights (ftlkit.publish)
        self.previous_checkpoint_file = self.path / runfolder.PREVIOUS_CHECKPOINT_FILE
        self.lock_file = self.path / runfolder.LOCK_FILE
        self.episodes_dir = self.path / runfolder.EPISODES_DIR
        self.done_file = self.path / runfolder.DONE_FILE
        self.checkpoint_step: int | None = None  # environment step of the latest checkpoint known intact

    @property
    def complete(self) -> bool:
        return runfolder.is_complete(self.path)

    @property
    def has_checkpoint(self) -> bool:
        return self.checkpoint_file.exists()

    def check_compatible(self, params: dict[str, Any]) -> None:
        """Refuse a config that differs from the one this folder was started with."""
        if not self.params_file.exists():
            return
        old = read_params(self.path)
        differ = runfolder.config_differences(old, params)
        if differ:
            rows = "; ".join(f"{k}: run has {old.get(k)!r}, asked {params.get(k)!r}" for k in differ)
            raise ConfigError(f"out: {self.path} holds a run with another configuration ({rows}). "
                              f"Use another --out folder, or the same parameters to resume.")

    @contextlib.contextmanager
    def writer(self) -> Iterator[None]:
        """Be the folder's one writer for the block: a second one is refused (RunLockedError). A write
        that fails for lack of space is reported with the checkpoint that survives it."""
        with exclusive_lock(self.lock_file, f"out: the run folder {self.path}"):
            try:
                yield
            except DiskFullError as err:
                if self.checkpoint_step is None:
                    intact = "no checkpoint was written yet: free space and rerun to start the run again"
                else:
                    intact = (f"the previous checkpoint, at environment step {self.checkpoint_step:,}, is intact "
                              f"({self.checkpoint_file}): free space and rerun to resume from it")
                raise DiskFullError(f"{err}; {intact}") from err

    def start(self, params: dict[str, Any]) -> None:
        """Create the folder and write params.yaml (after check_compatible)."""
        self.path.mkdir(parents=True, exist_ok=True)
        self.episodes_dir.mkdir(exist_ok=True)
        atomic_write_bytes(self.params_file, yaml.safe_dump(params, sort_keys=False).encode())

    def config(self) -> Config:
        return params_config(read_params(self.path))

    def source_folder(self) -> Path | None:
        """A transfer's source: the absolute path that ftlkit.experiment.transfer_run stores, or a published
        run's folder name (ftlkit.publish.portable_params) beside the run; None for a source or baseline."""
        source = read_params(self.path).get("source")
        if source is None:
            return None
        return Path(source) if Path(source).is_absolute() else self.path.parent / source

    # -- csv logs ---------------------------------------------------------------------------
    def append_rows(self, path: Path, rows: list[dict[str, Any]]) -> None:
        if not rows:
            return
        size = path.stat().st_size if path.exists() else 0
        try:
            with open(path, "a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                if size == 0:
                    writer.writeheader()
                writer.writerows(rows)
                f.flush()
                os.fsync(f.fileno())
        except OSError as err:
            os.truncate(path, size)  # no partial row stays behind
            raise disk_full(path, err) from err

    def truncate_logs(self, step: int, updates: int) -> None:
        """Drop log rows written after the checkpoint at (`step`, `updates`): they are computed again."""
        for path, column, last in ((self.eval_file, "step", step), (self.train_file, "updates", updates)):
            if not path.exists():
                continue
            with open(path, newline="") as f:
                rows = list(csv.reader(f))
            if not rows:
                continue
            header = rows[0]
            index = header.index(column)
            body = [r for r in rows[1:] if len(r) == len(header) and int(r[index]) <= last]
            text = io.StringIO()
            csv.writer(text).writerows([header, *body])
            atomic_write_bytes(path, text.getvalue().encode())

    # -- checkpoints ------------------------------------------------------------------------
    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Write the checkpoint; the one it replaces becomes checkpoint.prev.pt."""
        buffer = io.BytesIO()
        torch.save(state, buffer)
        atomic_write_bytes(self.checkpoint_file, buffer.getvalue(), previous=self.previous_checkpoint_file)
        self.checkpoint_step = state["counters"]["step"]

    def load_checkpoint(self) -> dict[str, Any]:
        """The latest checkpoint (evaluation, a transfer's source); a corrupt one is a CorruptFileError."""
        return safe_load(self.checkpoint_file)

    def resume_checkpoint(self) -> dict[str, Any]:
        """The checkpoint to resume from: the latest, or where it is corrupt the previous one, with a
        RunWarning that says how many environment steps are computed again."""
        try:
            state = self.load_checkpoint()
        except CorruptFileError as err:
            if not self.previous_checkpoint_file.exists():
                raise CorruptFileError(f"{err}; there is no previous checkpoint to resume from: remove the run "
                                       f"folder {self.path} to start the run again") from None
            state = safe_load(self.previous_checkpoint_file)
            os.replace(self.previous_checkpoint_file, self.checkpoint_file)  # the corrupt latest gives way
            step, logged = state["counters"]["step"], self._logged_step()
            warnings.warn(f"{err}; resuming from the previous checkpoint {self.previous_checkpoint_file}, at "
                          f"environment step {step:,}; the logs reach step {logged:,}: {logged - step:,} environment "
                          f"steps are lost and computed again", RunWarning, stacklevel=2)
        self.checkpoint_step = state["counters"]["step"]
        return state

    def _logged_step(self) -> int:
        """The last environment step in train.csv or eval.csv (0 where neither has a row)."""
        steps = [0]
        for path in (self.train_file, self.eval_file):
            if path.exists():
                with open(path, newline="") as f:
                    steps += [int(row["step"]) for row in csv.DictReader(f) if (row.get("step") or "").isdigit()]
        return max(steps)

    def mark_done(self) -> None:
        atomic_write_bytes(self.done_file, b"")
