"""The project's error types and their exit codes. `ConfigError` is bad input; the others are faults
of a run that the command line reports as one `error: ...` line, each with its own exit code
(EXIT_CODES, NON_FINITE_EXIT_CODE; docs/reliability.md). Every other exception is a crash and keeps
its traceback (exit 1)."""

from __future__ import annotations

import json
from pathlib import Path


class ConfigError(ValueError):
    """Bad input from the user: a config key or value, a path, a grid, a run folder that does not fit.

    The message names the parameter and what is allowed."""


class RunLockedError(RuntimeError):
    """The run folder is being written by another process (the message names its PID and host)."""


class DiskFullError(OSError):
    """A file could not be written for lack of space; the message says what survives intact."""


class CorruptFileError(RuntimeError):
    """A file that is not whole: a checkpoint that cannot be read (truncated, overwritten), a published
    file that does not match its manifest, an eval.csv cut short; the message names the file."""


class NonFiniteError(FloatingPointError):
    """A loss or gradient norm became NaN or infinite (training), or a checkpoint's weights hold such values."""


class RunWarning(UserWarning):
    """Data was lost and the run goes on without it; the message says what and how much."""


# Exit codes of the faults reported as one `error: ...` line (docs/reliability.md); a crash exits 1.
# NonFiniteError has its own: the commands that train catch it apart from the others.
EXIT_CODES: dict[type[Exception], int] = {ConfigError: 2, RunLockedError: 3, DiskFullError: 5, CorruptFileError: 6}
NON_FINITE_EXIT_CODE = 4  # NonFiniteError: a loss or gradient norm became NaN or infinite


def exit_code(fault: Exception) -> int:
    """The exit code of a fault of EXIT_CODES (its own type's or the nearest base's)."""
    return next(code for kind, code in EXIT_CODES.items() if isinstance(fault, kind))


def one_line(fault: object) -> str:
    """The one line a fault is reported as, on the command line and as a notebook cell's whole error."""
    return f"error: {fault}"


def notebook_error(path: Path) -> tuple[str, str] | None:
    """The exception an executed notebook (papermill's output) stopped on, as its (type name, message);
    None where it holds no error output or cannot be read."""
    try:
        cells = json.loads(Path(path).read_text()).get("cells", [])
    except (OSError, ValueError, AttributeError):
        return None
    for cell in cells:
        for output in cell.get("outputs", []) if isinstance(cell, dict) else []:
            if isinstance(output, dict) and output.get("output_type") == "error":
                return str(output.get("ename")), str(output.get("evalue"))
    return None
