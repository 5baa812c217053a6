"""The run folder's one writer (RunDir): its params, logs, checkpoints, lock and done marker.

What the folder holds, and the names and columns its readers rely on: ftlkit.training.run_files.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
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
from torch import Tensor

from ftlkit.config import Config
from ftlkit.errors import ConfigError, CorruptFileError, DiskFullError, NonFiniteError, RunWarning
from ftlkit.files import atomic_write_bytes, disk_full
from ftlkit.locks import exclusive_lock
from ftlkit.training import run_files
from ftlkit.training.run_files import check_manifest, has_manifest, params_config, read_params
from ftlkit.transfer.fractional import Audit

# What a run's checkpoint holds (ftlkit.training.train.checkpoint writes it); a file without one of them is no
# checkpoint.
CHECKPOINT_KEYS = ("agent", "optimizers", "counters", "rng", "episodes")


def safe_load(path: Path, data: bytes | None = None) -> Any:
    """torch.load with weights_only=True (of `data`, the bytes read from path, where given); a file that
    would run code on load is refused, and one that is not a whole checkpoint (truncated, overwritten) is
    a CorruptFileError that names it."""
    source = io.BytesIO(path.read_bytes() if data is None else data)
    if not zipfile.is_zipfile(source):  # a torch checkpoint is a zip archive, its directory at the end
        raise CorruptFileError(f"{path}: corrupt checkpoint, not a whole torch archive (truncated?)")
    source.seek(0)
    try:
        return torch.load(source, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise ConfigError(
            f"{path}: refused to load, it holds objects other than tensors and plain data "
            f"(loading it would run code): {err}"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile) as err:
        raise CorruptFileError(f"{path}: corrupt checkpoint, it cannot be read ({err})") from None


def crc_error(path: Path, data: bytes) -> str | None:
    """The first member of a torch archive whose bytes fail the archive's own CRC-32 (a checkpoint
    written before digests existed is checked this way); None where all pass."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        try:
            bad = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
            return f"{path}: corrupt checkpoint, it cannot be read ({err})"
    return None if bad is None else f"{path}: corrupt checkpoint, its member {bad} fails its CRC-32 (bytes changed)"


def non_finite(weights: dict[str, Tensor]) -> str | None:
    """The first tensor of `weights` that holds a NaN or an infinity, as 'name (k of n values)'; None if none does."""
    for name, value in weights.items():
        if torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value).all():
            return f"{name} ({int((~torch.isfinite(value)).sum())} of {value.numel()} values)"
    return None


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.params_file = self.path / run_files.PARAMS_FILE
        self.eval_file = self.path / run_files.EVAL_FILE
        self.train_file = self.path / run_files.TRAIN_FILE
        self.checkpoint_file = self.path / run_files.CHECKPOINT_FILE
        self.weights_file = self.path / run_files.WEIGHTS_FILE  # a published source's weights (ftlkit.study.publish)
        self.previous_checkpoint_file = self.path / run_files.PREVIOUS_CHECKPOINT_FILE
        self.digest_file = self.path / run_files.CHECKPOINT_DIGEST_FILE
        self.lock_file = self.path / run_files.LOCK_FILE
        self.episodes_dir = self.path / run_files.EPISODES_DIR
        self.done_file = self.path / run_files.DONE_FILE
        self.checkpoint_step: int | None = None  # environment step of the latest checkpoint known intact
        self.checkpoint_digest: str | None = None  # the sha256 of checkpoint.pt as this process wrote or verified it

    @property
    def complete(self) -> bool:
        return run_files.is_complete(self.path)

    @property
    def has_checkpoint(self) -> bool:
        return self.checkpoint_file.exists()

    def check_compatible(self, params: dict[str, Any]) -> None:
        """Refuse a config that differs from the one this folder was started with."""
        if not self.params_file.exists():
            return
        old = read_params(self.path)
        differ = run_files.config_differences(old, params)
        if differ:
            rows = "; ".join(f"{k}: run has {old.get(k)!r}, asked {params.get(k)!r}" for k in differ)
            raise ConfigError(
                f"out: {self.path} holds a run with another configuration ({rows}). "
                f"Use another --out folder, or the same parameters to resume."
            )

    @contextlib.contextmanager
    def writer(self) -> Iterator[None]:
        """Be the folder's one writer for the block: a second one is refused (RunLockedError). A write
        that fails for lack of space is reported with the checkpoint that survives it."""
        with exclusive_lock(self.lock_file, f"out: the run folder {self.path}", option="out"):
            try:
                yield
            except DiskFullError as err:
                if self.checkpoint_step is None:
                    intact = "no checkpoint was written yet: free space and rerun to start the run again"
                else:
                    intact = (
                        f"the previous checkpoint, at environment step {self.checkpoint_step:,}, is intact "
                        f"({self.checkpoint_file}): free space and rerun to resume from it"
                    )
                raise DiskFullError(f"{err}; {intact}") from err

    def start(self, params: dict[str, Any]) -> None:
        """Create the folder and write params.yaml (after check_compatible)."""
        self.path.mkdir(parents=True, exist_ok=True)
        self.episodes_dir.mkdir(exist_ok=True)
        atomic_write_bytes(self.params_file, yaml.safe_dump(params, sort_keys=False).encode())

    def config(self) -> Config:
        return params_config(read_params(self.path))

    def source_folder(self) -> Path | None:
        """A transfer's source: the absolute path that ftlkit.training.experiment.transfer_run stores, or a published
        run's folder name (ftlkit.study.publish.portable_params) beside the run; None for a source or baseline."""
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
    def write_audit(self, audit: Audit) -> None:
        """transfer.csv, init.pt (the target's own initialisation) and transferred.pt (before training)."""
        torch.save({k: v.cpu() for k, v in audit.init.items()}, self.path / run_files.INIT_FILE)
        torch.save({k: v.cpu() for k, v in audit.transferred.items()}, self.path / run_files.TRANSFERRED_FILE)
        with open(self.path / run_files.TRANSFER_FILE, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=run_files.TRANSFER_COLUMNS)
            writer.writeheader()
            writer.writerows(audit.rows)

    def save_checkpoint(self, state: dict[str, Any]) -> None:
        """Write the checkpoint; the one it replaces becomes checkpoint.prev.pt. The digest file lists the
        sha256 of the new one before it is renamed into place, and of both checkpoints after: a crash at any
        moment leaves each checkpoint file listed. A state whose weights are not finite is never written."""
        bad = non_finite(state.get("agent", {}))
        if bad is not None:
            raise NonFiniteError(
                f"the agent's weights hold non-finite values ({bad}) at environment step "
                f"{state['counters']['step']:,}; not checkpointed, the last good checkpoint "
                f"is {self.checkpoint_file}"
            )
        buffer = io.BytesIO()
        torch.save(state, buffer)
        data = buffer.getvalue()
        digest = sha256(data)
        replaced = self.checkpoint_digest  # the checkpoint.pt that becomes checkpoint.prev.pt
        kept = {} if replaced in (None, digest) else {replaced: run_files.PREVIOUS_CHECKPOINT_FILE}
        self._write_digests({**(self._digests() or {}), **kept, digest: run_files.CHECKPOINT_FILE})
        atomic_write_bytes(self.checkpoint_file, data, previous=self.previous_checkpoint_file)
        self._write_digests({digest: run_files.CHECKPOINT_FILE, **kept})
        self.checkpoint_step, self.checkpoint_digest = state["counters"]["step"], digest

    def _write_digests(self, digests: dict[str, str]) -> None:
        """The digest file: one `sha256  name` line per checkpoint file, the name it was written under."""
        atomic_write_bytes(self.digest_file, "".join(f"{d}  {name}\n" for d, name in digests.items()).encode())

    def _digests(self) -> dict[str, str] | None:
        """The digest file's sha256 -> file name; None for a run written before digests existed."""
        try:
            text = self.digest_file.read_text()
        except FileNotFoundError:
            return None
        return dict(line.split(None, 1) for line in text.splitlines() if len(line.split(None, 1)) == 2)

    def read_checkpoint(self, path: Path) -> tuple[dict[str, Any], str]:
        """A checkpoint file of this folder and its sha256, verified: the sha256 listed in the digest file
        (a run written before digests existed: the archive's own CRC-32s), a checkpoint's keys
        (CHECKPOINT_KEYS), else a CorruptFileError that names it; weights that are not finite, a
        NonFiniteError."""
        try:
            data = path.read_bytes()  # before the digests: a checkpoint written meanwhile is listed already
        except FileNotFoundError:
            raise CorruptFileError(f"{path}: missing") from None
        digest, listed = sha256(data), self._digests()
        if listed is not None and digest not in listed:
            raise CorruptFileError(
                f"{path}: corrupt checkpoint, its sha256 {digest} is not the one written with "
                f"it ({self.digest_file}): its bytes changed, or another file took its place"
            )
        state = safe_load(path, data)
        if listed is None and (error := crc_error(path, data)):
            raise CorruptFileError(error)
        missing = [k for k in CHECKPOINT_KEYS if not isinstance(state, dict) or k not in state]
        if missing:
            raise CorruptFileError(
                f"{path}: not a run's checkpoint, it lacks {', '.join(missing)} (another file "
                f"copied over it, e.g. a published weights.pt?)"
            )
        bad = non_finite(state["agent"])
        if bad is not None:
            raise NonFiniteError(f"{path}: the agent's weights hold non-finite values ({bad}): not a good checkpoint")
        return state, digest

    def load_checkpoint(self) -> dict[str, Any]:
        """The latest checkpoint, verified (read_checkpoint; evaluation, a transfer's source, publishing)."""
        state, self.checkpoint_digest = self.read_checkpoint(self.checkpoint_file)
        return state

    def agent_weights(self) -> dict[str, Tensor]:
        """The agent's weights (never optimisers, counters or RNG states): of the latest checkpoint, or of a
        published source's weights.pt once its run matches its manifest; non-finite ones are a NonFiniteError."""
        if not self.weights_file.exists():
            return self.load_checkpoint()["agent"]
        if has_manifest(self.path):
            check_manifest(self.path)
        weights = safe_load(self.weights_file)
        bad = non_finite(weights) if isinstance(weights, dict) else None
        if bad is not None:
            raise NonFiniteError(f"{self.weights_file}: the agent's weights hold non-finite values ({bad})")
        return weights

    def resume_checkpoint(self) -> dict[str, Any]:
        """The checkpoint to resume from: the latest, or where it is corrupt or not finite the previous one,
        with a RunWarning that names both and says how many environment steps are computed again."""
        try:
            state = self.load_checkpoint()
        except (CorruptFileError, NonFiniteError) as err:
            if not self.previous_checkpoint_file.exists():
                raise CorruptFileError(
                    f"{err}; there is no previous checkpoint to resume from: remove the run "
                    f"folder {self.path} to start the run again"
                ) from None
            try:
                state, self.checkpoint_digest = self.read_checkpoint(self.previous_checkpoint_file)
            except (CorruptFileError, NonFiniteError) as previous:
                raise CorruptFileError(
                    f"{err}; the previous checkpoint cannot serve either ({previous}): remove "
                    f"the run folder {self.path} to start the run again"
                ) from None
            os.replace(self.previous_checkpoint_file, self.checkpoint_file)  # the corrupt latest gives way
            step, logged = state["counters"]["step"], self._logged_step()
            warnings.warn(
                f"{err}; resuming from the previous checkpoint {self.previous_checkpoint_file}, at "
                f"environment step {step:,}; the logs reach step {logged:,}: {logged - step:,} environment "
                f"steps are lost and computed again",
                RunWarning,
                stacklevel=2,
            )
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
