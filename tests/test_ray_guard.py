"""A local Ray instance ends with the study that started it, even when the study is killed by SIGKILL
(issue 45): without the guard, Ray's dashboard and runtime-env agents outlived it by about 3 minutes."""

import signal
import subprocess
import sys

import psutil
import pytest

DRIVER = """
import time
from ftlkit.study.ray_backend import start_local_ray
start_local_ray(1)
time.sleep(5)  # Ray's agents are started by its raylet after ray.init returns
print("started", flush=True)
time.sleep(600)
"""


def ray_processes(driver: psutil.Process) -> list[psutil.Process]:
    """The driver's descendants but the guard (which has no Ray in its command line)."""
    return [p for p in driver.children(recursive=True) if "ray" in " ".join(p.cmdline()).lower()]


@pytest.mark.slow
def test_a_local_ray_instance_dies_with_a_study_killed_by_sigkill():
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "started"
        started = ray_processes(psutil.Process(proc.pid))
        assert {"ray::DashboardAgent", "ray::RuntimeEnvAgent"} <= {" ".join(p.cmdline()).strip() for p in started}
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    _, alive = psutil.wait_procs(started, timeout=20)
    assert not [p for p in alive if p.status() != psutil.STATUS_ZOMBIE], alive
