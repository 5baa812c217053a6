"""Atomic file writes (light: the standard library only), for the run folder, the replay and publishing,
and the one-line faults of a folder that cannot be written."""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

from ftlkit.errors import ConfigError, DiskFullError

# What a write into a folder that cannot take it raises: a full disk, or a folder it may not write.
FULL_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
READ_ONLY_ERRNOS = (errno.EROFS, errno.EACCES, errno.EPERM)


def temporary_path(path: Path) -> Path:
    """A temporary name beside path, unique to this process (host and PID)."""
    return path.with_name(f"{path.name}.{socket.gethostname()}-{os.getpid()}.tmp")


def disk_full(path: Path, err: OSError) -> OSError:
    """The error to raise for a failed write of path: a DiskFullError where the device is full."""
    if err.errno == errno.ENOSPC:
        return DiskFullError(f"could not write {path}: no space left on the device")
    return err


def write_fault(option: str, folder: Path, err: OSError, survives: str) -> OSError | ConfigError:
    """The one-line fault of a write into folder (given by the command's option) that failed: a full disk
    (DiskFullError), a folder that may not be written (ConfigError, bad input), else err itself (a crash);
    `survives` says what state it leaves."""
    if isinstance(err, DiskFullError) or err.errno in FULL_ERRNOS:
        written = str(err) if isinstance(err, DiskFullError) else f"could not write into {folder}: no space left"
        return DiskFullError(f"{written}; {survives} once there is space")
    if err.errno in READ_ONLY_ERRNOS:
        return ConfigError(f"{option}: cannot write into {folder} ({err.strerror}); {survives} once it is writable")
    return err


def atomic_write_bytes(path: Path, data: bytes, previous: Path | None = None) -> None:
    """Write to a temporary file, fsync, rename: the old file stays whole until the new one is.
    A write that fails leaves no partial file behind. With `previous`, the old file keeps that
    second name (a hard link made before the rename): `path` exists at every moment."""
    tmp = temporary_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if previous is not None and path.exists():
            link = temporary_path(previous)
            link.unlink(missing_ok=True)  # left by a crash of this process between link and rename
            os.link(path, link)
            os.replace(link, previous)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise disk_full(path, err) from err
