"""papermill with the notebook's kernel on Unix sockets of its own instead of TCP ports.

jupyter_client finds a kernel five free TCP ports by binding and releasing them, and the kernel binds
them a moment later; a process that takes one meanwhile (another papermill, a Ray worker) kills the
kernel at its start: "Kernel died before replying to kernel_info". Sockets in a fresh private folder
cannot be taken. `python -m ftlkit.study.papermill_engine` is papermill's command line with this engine as its
default (execute.papermill_command); in-process, `papermill.execute_notebook(..., engine_name=ENGINE)`.
"""

from __future__ import annotations

import os
import tempfile

from papermill.cli import papermill
from papermill.engines import NBClientEngine, papermill_engines
from traitlets.config import Config

ENGINE = "unix-sockets"


class UnixSocketEngine(NBClientEngine):
    """nbclient's engine, the kernel's channels on Unix sockets in a temporary folder (removed after)."""

    @classmethod
    def execute_managed_notebook(cls, nb_man, kernel_name, **kwargs):
        with tempfile.TemporaryDirectory(prefix="ftlkit-kernel-") as folder:
            sockets = Config({"KernelManager": {"transport": "ipc", "ip": os.path.join(folder, "channel")}})
            return super().execute_managed_notebook(nb_man, kernel_name, config=sockets, **kwargs)


papermill_engines.register(ENGINE, UnixSocketEngine)

if __name__ == "__main__":
    papermill_engines.register(None, UnixSocketEngine)
    papermill(prog_name="papermill")
