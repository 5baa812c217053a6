"""papermill with the notebook's kernel on Unix sockets of its own instead of TCP ports.

jupyter_client finds a kernel five free TCP ports by binding and releasing them, and the kernel binds
them a moment later; a process that takes one meanwhile (another papermill, a Ray worker) kills the
kernel at its start: "Kernel died before replying to kernel_info". Sockets in a fresh private folder
cannot be taken. In-process: `papermill.execute_notebook(..., engine_name=ENGINE)`.

ftlkit's papermill plugin (pyproject.toml's entry point `papermill.engine`): papermill loads it when it
starts, so in ftlkit's environment the design card's `papermill 02_transfer.ipynb out.ipynb -p omega 0.3`
runs as a researcher expects (docs/notebooks.md):

- this engine is papermill's default: no port race, and no ipykernel warning about TCP;
- a notebook stopped by one of ftlkit's faults (the kernel's one `error:` line, study.parameters.
  one_line_faults) ends papermill's command in that line, exit status 1, without papermill's own frames;
- a notebook executed onto itself stays unchanged in `git status` (nbclean.refresh).

`python -m ftlkit.study.papermill_engine` is papermill's command line with this engine as its default
where the plugin is not installed (ftlkit on PYTHONPATH only); the study runs its notebooks so.
"""

from __future__ import annotations

import os
import sys
import tempfile

from papermill.engines import NBClientEngine, papermill_engines
from papermill.exceptions import PapermillExecutionError
from traitlets.config import Config

from ftlkit import nbclean
from ftlkit.errors import one_line

ENGINE = "unix-sockets"


class UnixSocketEngine(NBClientEngine):
    """nbclient's engine, the kernel's channels on Unix sockets in a temporary folder (removed after)."""

    @classmethod
    def execute_notebook(cls, nb, kernel_name, output_path=None, **kwargs):
        """Execute, then refresh git's index for the written notebook (papermill's last write is these bytes
        again: git then compares the contents, through the filter, and finds them the committed text)."""
        nb = super().execute_notebook(nb, kernel_name, output_path=output_path, **kwargs)
        if output_path and "://" not in str(output_path):
            nbclean.refresh(output_path)
        return nb

    @classmethod
    def execute_managed_notebook(cls, nb_man, kernel_name, **kwargs):
        with tempfile.TemporaryDirectory(prefix="ftlkit-kernel-") as folder:
            sockets = Config({"KernelManager": {"transport": "ipc", "ip": os.path.join(folder, "channel")}})
            return super().execute_managed_notebook(nb_man, kernel_name, config=sockets, **kwargs)


def is_one_line_fault(error: BaseException) -> bool:
    """Whether papermill raised a notebook's ftlkit fault: its cell's error output is the one `error:` line."""
    return isinstance(error, PapermillExecutionError) and error.traceback == [one_line(error.evalue)]


def _excepthook(etype, value, tb, _default=sys.excepthook) -> None:
    """A one-line fault ends the command in that line; anything else keeps its traceback (a crash)."""
    if is_one_line_fault(value):
        print(value.traceback[0], file=sys.stderr)
    else:
        _default(etype, value, tb)


papermill_engines.register(ENGINE, UnixSocketEngine)
papermill_engines.register(None, UnixSocketEngine)
sys.excepthook = _excepthook

if __name__ == "__main__":
    from papermill.cli import papermill

    papermill(prog_name="papermill")
