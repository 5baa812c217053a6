"""The sweep on a local Ray instance (--backend ray): the smoke grid with the real notebooks, tiny runs.

One Ray instance (2 CPUs, no dashboard, no usage stats, listening on loopback only) serves the module. The main study is
swept once (module fixture): before it, one baseline's training is SIGKILLed halfway, so the
sweep resumes it. A second study reuses the finished source and corrupts a baseline's checkpoint.
"""

import os

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # before Ray is imported: nothing leaves the machine

import ipaddress
import shutil
import signal
import subprocess
import sys
import time

import pandas as pd
import psutil
import pytest
import ray
import yaml

from ftlkit import study
from ftlkit.__main__ import main

OVERRIDES = {"parallel": False, "threads": 1}
# The smoke grid: one target, one source set, two omegas, two seeds, the baseline.
SECTION = {
    "targets": {"walker2d": [["halfcheetah", "hopper"]]},
    "omegas": [0.2, 0.0],
    "seeds": [0, 1],
    "source_seed": 0,
    "source_steps": 400,
    "target_steps": 400,
    "baseline": True,
    "report": {"final_window": 200, "n_boot": 100},
    "overrides": OVERRIDES,
    "resources": {"num_cpus": 1, "num_gpus": 0},
}
KILLED = "baseline_walker2d_s0"


@pytest.fixture(scope="module")
def local_ray():
    study.start_local_ray(2, object_store_memory=80 * 2**20)
    yield
    ray.shutdown()


def is_loopback(ip):
    address = ipaddress.ip_address(ip.split("%")[0])
    return (getattr(address, "ipv4_mapped", None) or address).is_loopback


def test_the_local_ray_listens_on_loopback_only(local_ray):
    """Every listening socket of every Ray process (GCS, raylet, agents, workers) is on 127.0.0.1."""
    ray.get(ray.remote(lambda: 0).remote())  # a worker started too
    listening = []
    for process in psutil.Process().children(recursive=True):
        with_ports = [c.laddr for c in process.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        listening += [(process.name(), a.ip, a.port) for a in with_ports]
    names = {name for name, _, _ in listening}
    assert any("gcs_server" in n for n in names) and any("raylet" in n for n in names), listening
    assert all(is_loopback(ip) for _, ip, _ in listening), [s for s in listening if not is_loopback(s[1])]
    assert is_loopback(ray.util.get_node_ip_address())


def write_grid(path, **changes):
    path.write_text(yaml.safe_dump({"smoke": {**SECTION, **changes}}))
    return path


def kill_halfway(folder):
    """Train the baseline as its notebook would; SIGKILL it once its first evaluation after step 0 is written."""
    cmd = [
        sys.executable,
        "-m",
        "ftlkit",
        "train",
        "--params",
        "smoke",
        "--tasks",
        "walker2d",
        "--seed",
        "0",
        "--no-progress",
        "--out",
        str(folder),
        "--set",
        f"steps={SECTION['target_steps']}",
        *[f"--set={k}={str(v).lower()}" for k, v in OVERRIDES.items()],
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    evals, deadline = folder / "eval.csv", time.time() + 300
    while (
        not (evals.exists() and len(evals.read_text().splitlines()) > 2)
        and proc.poll() is None
        and time.time() < deadline
    ):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and not (folder / "done").exists()  # killed mid-run


def files(root):
    """Every file's mtime but the locks' (a study writes its holder into study.lock)."""
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file() and p.suffix != ".lock"}


@pytest.fixture(scope="module")
def swept(local_ray, tmp_path_factory):
    """The smoke grid swept once on Ray through the CLI, one baseline killed halfway before."""
    base = tmp_path_factory.mktemp("sweep")
    root, grid = base / "study", write_grid(base / "grid.yaml")
    runs = study.expand(grid, "smoke")
    killed = root / KILLED
    kill_halfway(killed)
    episodes = sorted((killed / "episodes").iterdir())
    before = {
        "first_episode": (episodes[0], episodes[0].read_bytes(), episodes[0].stat().st_mtime_ns),
        "steps": pd.read_csv(killed / "eval.csv")["step"].max(),
    }
    args = ["sweep", str(grid), "--profile", "smoke", "--backend", "ray", "--out", str(root), "--retries", "1"]
    return {"root": root, "runs": runs, "args": args, "killed": before, "rc": main(args)}


@pytest.mark.slow
def test_every_run_completes_once(swept, capsys):
    root, runs = swept["root"], swept["runs"]
    assert swept["rc"] == 0
    assert all((root / r.out / "done").exists() and (root / r.executed).exists() for r in runs if r.kind != "report")
    for run in runs:
        assert (root / run.log).read_text().count(f"== {run.name}: attempt") == 1, run.name
    # Ray started each transfer after its source had finished, and the report after every run.
    source = root / runs[0].out / "done"
    assert all(
        (root / r.out / "params.yaml").stat().st_mtime >= source.stat().st_mtime for r in runs if r.kind == "transfer"
    )
    html = root / "report.html"
    assert all(html.stat().st_mtime >= (root / r.out / "done").stat().st_mtime for r in runs if r.kind != "report")
    assert (root / "tables" / "overall_omega0.2.csv").exists()


@pytest.mark.slow
def test_a_second_invocation_runs_nothing(swept, capsys):
    root = swept["root"]
    before = files(root)
    assert main(swept["args"]) == 0
    assert "study: 0 done, 8 skipped, 0 failed, 0 blocked" in capsys.readouterr().out
    assert files(root) == before  # no file written, no attempt logged


@pytest.mark.slow
def test_the_run_killed_halfway_is_resumed(swept):
    folder = swept["root"] / KILLED
    first, data, mtime = swept["killed"]["first_episode"]
    assert first.read_bytes() == data and first.stat().st_mtime_ns == mtime  # the prefill was not done again
    ev = pd.read_csv(folder / "eval.csv")
    assert not ev.duplicated(["step", "task", "episode"]).any()
    assert swept["killed"]["steps"] < SECTION["target_steps"] <= ev["step"].max() and (folder / "done").exists()
    assert pd.read_csv(folder / "train.csv")["updates"].is_unique


@pytest.mark.slow
def test_a_failed_run_is_retried_reported_and_the_others_complete(swept, tmp_path, capsys):
    """A baseline whose checkpoint is corrupt fails on resuming, twice; the transfer still completes."""
    root, grid = tmp_path / "study", write_grid(tmp_path / "grid.yaml", omegas=[0.2], seeds=[0])
    runs = study.expand(grid, "smoke")
    shutil.copytree(swept["root"] / runs[0].out, root / runs[0].out)  # the finished source
    bad = root / "baseline_walker2d_s0"
    bad.mkdir()
    (bad / "checkpoint.pt").write_bytes(b"not a checkpoint")
    status = study.run_study(runs, root, max_parallel=2, retries=1, backend="ray")
    transfer = "transfer_walker2d_from_halfcheetah+hopper_w0.2_s0"
    assert status == {runs[0].name: "skipped", bad.name: "failed", transfer: "done", "report": "blocked"}
    log = (bad / "log.txt").read_text()
    assert "== baseline_walker2d_s0: attempt 1 of 2" in log and "== baseline_walker2d_s0: attempt 2 of 2" in log
    assert log.count("checkpoint.pt: corrupt checkpoint") >= 2 and (root / transfer / "done").exists()
    out = capsys.readouterr().out
    assert f"FAILED baseline_walker2d_s0 after 2 attempt(s): folder {bad}, log {bad / 'log.txt'}" in out
    assert "BLOCKED report: it depends on baseline_walker2d_s0" in out
