"""The ray backend: one Ray task per run, given the ObjectRefs of the runs it depends on."""

from __future__ import annotations

import ipaddress
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ftlkit.errors import ConfigError
from ftlkit.study.execute import Progress, execute_run
from ftlkit.study.spec import RunSpec, run_memory
from ftlkit.training.memory import size_text
from ftlkit.training.run_files import RunStatus

# Ray's own switch for a node that only this machine reaches (its default on macOS and Windows):
# "0" gives the node the address 127.0.0.1, so that its GCS, raylet and agents listen on loopback only.
RAY_LOCAL_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
# The guard of a local Ray instance: it follows the processes that ray.init started and their descendants
# (Ray's agents among them) and kills them once the process that started Ray ends, even by SIGKILL (its
# stdin then closes), or shuts Ray down; without it Ray's agents outlive a killed study by minutes.
GUARD = """
import select, sys, psutil
roots, known = [int(pid) for pid in sys.argv[1:]], {}
while True:
    for pid in roots:
        try:
            root = psutil.Process(pid)
            known.update({p.pid: p for p in [root, *root.children(recursive=True)]})
        except psutil.Error:
            pass
    if select.select([sys.stdin], [], [], 1.0)[0]:  # end of file: the process that started Ray has ended
        break
for process in known.values():
    try:
        process.kill()  # psutil checks that the PID is still that process's
    except psutil.Error:
        pass
"""
_guards: list[subprocess.Popen] = []  # the guards of the local instances this process started


def _ray_task(run: RunSpec, root: Path, retries: int, *dependencies: RunStatus) -> RunStatus:
    """A run as a Ray task: Ray passes the outcomes of the runs it depends on once they are finished."""
    if any(outcome != RunStatus.DONE for outcome in dependencies):
        return RunStatus.BLOCKED
    return RunStatus.DONE if execute_run(run, root, retries) else RunStatus.FAILED


def ray_options(resources: Mapping[str, Any], cluster: Mapping[str, float], memory: int = 0) -> dict[str, Any]:
    """The Ray task options of a run's resources and memory in bytes (run_memory; 0: none asked);
    num_gpus 'auto' is 1 where the cluster has a GPU."""
    gpus = resources["num_gpus"]
    if gpus == "auto":
        gpus = 1 if cluster.get("GPU", 0) > 0 else 0
    return {"num_cpus": resources["num_cpus"], "num_gpus": gpus, **({"memory": memory} if memory else {})}


def _ray_start(address: str | None, pending: list[RunSpec]) -> bool:
    """Connect to the cluster at address, or start a local instance; True if this call started Ray."""
    import ray

    if ray.is_initialized():
        return False
    if address is not None:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
        ray.init(address=address, log_to_driver=False)
    else:  # every run must fit: a request above the node's CPUs would wait forever
        start_local_ray(max([os.cpu_count() or 1] + [r.resources["num_cpus"] for r in pending]))
    return True


def start_local_ray(num_cpus: int, **options: Any) -> None:
    """Start a Ray instance on this machine that listens on loopback (127.0.0.1) only: Ray has no
    authentication. No dashboard, no usage statistics; options go to ray.init. Its processes end with
    this one, even when it is killed by SIGKILL (a guard process, GUARD)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # nothing leaves the machine
    before = os.environ.get(RAY_LOCAL_ONLY)
    os.environ[RAY_LOCAL_ONLY] = "0"
    import psutil

    children = {p.pid for p in psutil.Process().children()}
    import ray
    from ray._private import ray_constants

    cluster = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False  # the switch RAY_LOCAL_ONLY sets when Ray is imported after it
    try:
        ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, **options)
    finally:  # a later ray.init(address=...) in this process connects to a cluster as usual
        ray_constants.ENABLE_RAY_CLUSTER = cluster
        if before is None:
            del os.environ[RAY_LOCAL_ONLY]
        else:
            os.environ[RAY_LOCAL_ONLY] = before
    started = [str(p.pid) for p in psutil.Process().children() if p.pid not in children]
    _guards.append(
        subprocess.Popen([sys.executable, "-c", GUARD, *started], stdin=subprocess.PIPE, start_new_session=True)
    )
    node = ray.util.get_node_ip_address()
    if not ipaddress.ip_address(node).is_loopback:
        ray.shutdown()
        raise RuntimeError(
            f"the local Ray instance took the address {node}, not loopback: its servers would "
            f"listen on the network (see docs/reliability.md)"
        )


def stop_started_ray() -> None:
    """Shut down the local Ray instances that this process started (at the study's end, or its SIGTERM), and
    let their guards stop whatever outlives the shutdown; a cluster of one's own is only disconnected from."""
    if "ray" in sys.modules and sys.modules["ray"].is_initialized():
        sys.modules["ray"].shutdown()
    while _guards:
        guard = _guards.pop()
        if guard.stdin is not None:
            guard.stdin.close()
        guard.wait(timeout=60)


def _check_feasible(options: Mapping[str, dict[str, Any]]) -> None:
    """Refuse runs that no node of the cluster can hold (Ray would leave them waiting forever)."""
    import ray

    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    for name, option in options.items():
        need = {"CPU": option["num_cpus"], "GPU": option["num_gpus"], "memory": option.get("memory", 0)}
        if not any(all(node.get(k, 0) >= v for k, v in need.items()) for node in nodes):
            raise ConfigError(
                f"{name}: asks for {need['CPU']} CPUs, {need['GPU']} GPUs and {size_text(need['memory'])} "
                f"of memory, which no node of the Ray cluster has (set the grid's resources; the "
                f"memory is the run's estimate, ftlkit.training.memory)"
            )


def run_ray(
    pending: list[RunSpec], root: Path, max_parallel: int | None, retries: int, address: str | None, progress: Progress
) -> None:
    """The pending runs as Ray tasks, each given the ObjectRefs of the runs it depends on.

    Without max_parallel every run is handed to Ray at once and Ray starts each when its
    dependencies are finished and its resources are free. With it, at most max_parallel runs are
    handed to Ray at a time, in dependency order, those whose dependencies are finished first.
    A Ray task is retried by Ray only when its worker or node dies (max_retries); a failed
    notebook is retried by execute_run, each attempt in the run's log. No run is handed to Ray after
    a fault of publishing (progress.fault).
    """
    import ray

    started = _ray_start(address, pending)
    try:
        cluster = ray.cluster_resources()
        options = {run.name: ray_options(run.resources, cluster, run_memory(run)) for run in pending}
        _check_feasible(options)
        task = ray.remote(_ray_task)
        rank = {run.name: i for i, run in enumerate(pending)}
        refs: dict[str, ray.ObjectRef] = {}
        running: dict[ray.ObjectRef, RunSpec] = {}
        while running or (pending and progress.fault is None):
            while pending and progress.fault is None and (max_parallel is None or len(running) < max_parallel):
                run = _next_ray_run(pending, refs, progress)
                if run is None:
                    break
                pending.remove(run)
                if progress.blocked(run):
                    progress.finish(run, RunStatus.BLOCKED)
                    continue
                dependencies = [refs[d] for d in run.depends_on if d in refs]
                refs[run.name] = task.options(name=run.name, max_retries=retries, **options[run.name]).remote(
                    run, root, retries, *dependencies
                )
                running[refs[run.name]] = run
            if not running:
                continue
            finished, _ = ray.wait(list(running), num_returns=1)
            for ref in sorted(finished, key=lambda r: rank[running[r].name]):
                run = running.pop(ref)
                try:
                    progress.finish(run, ray.get(ref))
                except ray.exceptions.RayError as err:  # the task itself died, or a dependency's did
                    outcome = RunStatus.BLOCKED if progress.blocked(run) else RunStatus.FAILED
                    progress.finish(run, outcome, f"Ray: {err}")
    finally:
        if started:
            stop_started_ray()


def _next_ray_run(pending: list[RunSpec], refs: Mapping[str, Any], progress: Progress) -> RunSpec | None:
    """The next run to hand to Ray: a blocked one, else the first whose dependencies are finished,
    else the first whose dependencies are all handed to Ray already (it waits there), unless one of
    them is a source with a gate (its transfers are handed on once it has passed)."""
    for run in pending:
        if progress.blocked(run) or progress.ready(run):
            return run
    for run in pending:  # a transfer waits here for a gated source to pass its gate (Progress.gated)
        if all(d in refs or d in progress.status for d in run.depends_on) and not progress.waits_for_gate(run):
            return run
    return None
