"""Exclusive OS-level locks (flock): one writer per run folder, one study process per run."""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from ftlkit.errors import RunLockedError
from ftlkit.files import write_fault


@contextlib.contextmanager
def exclusive_lock(path: Path, what: str, option: str | None = None, remove: bool = False) -> Iterator[None]:
    """Hold an exclusive OS lock on the file `path` (created if need be) for the block; `what` names
    the thing it guards in the refusal. The kernel releases the lock when its process dies, even by
    SIGKILL, so no stale lock is ever left. The file names the holder: PID, host and start time.
    With `option` (the command's option that gave the folder), a folder that cannot be written is
    one line of bad input (ftlkit.files.write_fault) instead of an OSError. With `remove`, the file
    goes when the block ends (removed while still held: a process that opens it then makes a new one,
    and one that opened it before is refused, as the lock is never waited for)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        f = open(path, "a+")
    except OSError as err:
        if option is None:
            raise
        raise write_fault(option, path.parent, err, "nothing was written, rerun") from err
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "a process that is just starting"
            raise RunLockedError(
                f"{what} is in use by another process ({holder}; lock {path}); wait for it to finish, or stop it"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"PID {os.getpid()} on host {socket.gethostname()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}\n")
        f.flush()
        try:
            yield
        finally:
            if remove:
                path.unlink(missing_ok=True)
            f.truncate(0)  # an empty lock file: no holder
