"""What trained a run, and for how long: DIR/sessions.csv, one row per process that trained it
(a resume starts a new row). Each row is rewritten at every checkpoint, so a killed process
leaves the row of its last checkpoint, which is where its successor resumes.

    started, host, cpu, cores, threads, device, precision, torch, code,
    start_step, end_step, wall_s
"""

from __future__ import annotations

import csv
import io
import os
import platform
import subprocess
import time
from datetime import UTC, datetime
from pathlib import Path

import torch

from ftlkit.files import atomic_write_bytes
from ftlkit.paths import REPO
from ftlkit.training.run_dir import RunDir
from ftlkit.training.run_files import SESSIONS_FILE

SESSION_COLUMNS = [
    "started",
    "host",
    "cpu",
    "cores",
    "threads",
    "device",
    "precision",
    "torch",
    "code",
    "start_step",
    "end_step",
    "wall_s",
]


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), or platform.processor() where there is none."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def code_version() -> str:
    """The git commit of the code that runs ('+dirty' with uncommitted changes), or '' outside a clone."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""
    return commit + ("+dirty" if dirty else "")


class Session:
    """This process's row of sessions.csv."""

    def __init__(self, run: RunDir, device: torch.device, dtype: torch.dtype, start_step: int):
        self.file = run.path / SESSIONS_FILE
        self.previous = [r for r in self._read() if int(r["end_step"]) <= start_step]
        self.t0 = time.perf_counter()
        self.row = {
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "host": platform.node(),
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "threads": torch.get_num_threads(),
            "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
            "precision": str(dtype).removeprefix("torch."),
            "torch": torch.__version__,
            "code": code_version(),
            "start_step": start_step,
            "end_step": start_step,
            "wall_s": 0.0,
        }

    def _read(self) -> list[dict[str, str]]:
        if not self.file.exists():
            return []
        with open(self.file, newline="") as f:
            return list(csv.DictReader(f))

    def update(self, step: int) -> None:
        """Record that this process has trained the run up to `step` (a checkpoint's step)."""
        self.row.update(end_step=step, wall_s=round(time.perf_counter() - self.t0, 1))
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=SESSION_COLUMNS)
        writer.writeheader()
        writer.writerows([*self.previous, self.row])
        atomic_write_bytes(self.file, text.getvalue().encode())
