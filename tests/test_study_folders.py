"""Tests of ftlkit.study's folders: what a study skips or runs again, one study at a time, each run's papermill
kernel on Unix sockets of its own and taken down with the study."""

import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from test_study import smoke_section, tiny, tiny_run  # noqa: F401 (fixtures)

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.config import read_yaml
from ftlkit.errors import RunLockedError
from ftlkit.locks import exclusive_lock
from ftlkit.study import publish
from ftlkit.training import video
from ftlkit.training.run_dir import CHECKPOINT_KEYS

from conftest import tiny_notebook

# ---------------------------------------------------------------- what a study skips, and one study at a time


def fake_execute(executed):
    """execute_run as a run's notebook would leave its folder: the params that the grid asks, a source's
    checkpoint, done."""

    def execute(run, root, retries=1):
        executed.append(run.name)
        if run.kind == "report":
            (root / "report.html").touch()
            return True
        (root / run.out).mkdir(parents=True, exist_ok=True)
        (root / run.out / "params.yaml").write_text(yaml.safe_dump(run.asked))
        if run.kind == "source":
            state = {"agent": {"w": torch.ones(1)}, "optimizers": {}, "counters": {}, "rng": {}, "episodes": []}
            assert tuple(state) == CHECKPOINT_KEYS  # a run's checkpoint, as RunDir reads it
            torch.save(state, root / run.out / "checkpoint.pt")
        (root / run.out / "done").touch()
        return True

    return execute


@pytest.fixture
def smoke_runs(monkeypatch):
    """The smoke grid's runs, each knowing the params.yaml it writes (run.asked), executed by fake_execute."""
    runs = study.expand(smoke_section(), "smoke")
    by_name = {r.name: r for r in runs}
    for run in runs:
        object.__setattr__(run, "asked", study.runner.asked_params(run, by_name))
    executed = []
    monkeypatch.setattr(study.runner, "execute_run", fake_execute(executed))
    monkeypatch.setattr(video, "PUBLISH_SEEDS", ())  # a stand-in checkpoint, not an agent: nothing to film
    return runs, executed


def test_a_run_folder_of_another_configuration_is_refused_or_run_again(tmp_path, smoke_runs, capsys):
    runs, executed = smoke_runs
    root, results = tmp_path / "study", tmp_path / "results"
    assert set(study.run_study(runs, root).values()) == {"done"} and len(executed) == len(runs)
    executed.clear()
    assert set(study.run_study(runs, root).values()) == {"skipped"} and executed == []  # the same params
    baseline = root / runs[1].out
    params = read_yaml(baseline / "params.yaml")
    (baseline / "params.yaml").write_text(yaml.safe_dump({**params, "steps": 300, "threads": 2}))
    with pytest.raises(
        ValueError,
        match=rf"{runs[1].name}: {re.escape(str(baseline))} holds a run with another "
        rf"configuration \(steps: folder has 300, grid asks 600\); remove it, or "
        rf"pass --rerun-changed",
    ):
        study.run_study(runs, root)
    assert executed == []
    status = study.run_study(runs, root, rerun_changed=True)
    assert executed == [runs[1].name, "report"] and status[runs[1].name] == "done"
    assert read_yaml(baseline / "params.yaml")["steps"] == 600
    # a published run of another omega: refused too, by its folder
    transfer = runs[2]
    published = results / transfer.out
    shutil.copytree(root / transfer.out, published)
    (published / "params.yaml").write_text(yaml.safe_dump({**transfer.asked, "omega": 0.5}))
    publish.write_manifest(published)
    with pytest.raises(
        ValueError,
        match=rf"{re.escape(str(published))} holds a run with another configuration "
        rf"\(omega: folder has 0.5, grid asks 0.2\)",
    ):
        study.run_study(runs, root, results=results)


def test_a_second_study_on_the_same_folders_is_refused_at_the_start(tmp_path, smoke_runs, capsys):
    runs, executed = smoke_runs
    root, results = tmp_path / "study", tmp_path / "results"
    for folder in (root, results):
        with exclusive_lock(folder / "study.lock", "test"):
            with pytest.raises(
                RunLockedError,
                match=rf"the (study|results) folder {folder} is in use by another "
                rf"process \(PID {os.getpid()}",
            ):
                study.run_study(runs, root, results=results)
    assert executed == [] and list(root.iterdir()) == []  # nothing written; its lock file gone as it gave up
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump(smoke_section()))
    with exclusive_lock(root / "study.lock", "test"):
        assert main(["study", "--grid", str(grid), "--profile", "smoke", "--out", str(root)]) == 3
    err = capsys.readouterr().err
    assert err.startswith(f"error: the study folder {root} is in use by another process") and err.count("\n") == 1


def test_a_run_complete_meanwhile_is_not_executed_again(tmp_path, tiny):
    run = tiny_run(tiny, "a")
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "notebook.ipynb").write_text("the notebook that completed it")
    (tmp_path / "a" / "done").touch()  # completed by another process after this study started
    assert study.execute_run(run, tmp_path)
    assert (tmp_path / "a" / "notebook.ipynb").read_text() == "the notebook that completed it"
    assert not (tmp_path / "a" / "log.txt").exists()


@pytest.mark.slow
def test_a_runs_kernel_talks_over_unix_sockets_of_its_own(tmp_path):
    """No TCP port that another process could take between jupyter_client's pick and the kernel's bind."""
    notebook = tiny_notebook(
        tmp_path / "sockets.ipynb",
        'out: str = "."',
        "from pathlib import Path\nfrom ipykernel import get_connection_info\n"
        'Path("connection.json").write_text(get_connection_info())',
    )
    assert study.execute_run(tiny_run(notebook, "a"), tmp_path, retries=0), (tmp_path / "a" / "log.txt").read_text()
    connection = json.loads((tmp_path / "connection.json").read_text())
    assert connection["transport"] == "ipc"
    folder = Path(connection["ip"]).parent
    assert folder.name.startswith("ftlkit-kernel-") and not folder.exists()


KILLED_STUDY = """
import sys
from pathlib import Path
from ftlkit import study
run = study.RunSpec("a", "source", (), None, None, 0, 1, (), sys.argv[1], {"out": "a"}, "a")
study.run_study([run], Path(sys.argv[2]), retries=0)
"""


@pytest.mark.slow
def test_a_killed_study_takes_its_papermill_and_kernel_with_it(tmp_path):
    import psutil

    notebook = tiny_notebook(
        tmp_path / "sleeper.ipynb",
        'out: str = "."',
        "import os, time\nfrom pathlib import Path\n"
        'Path("pids.txt").write_text(f"{os.getppid()} {os.getpid()}")\ntime.sleep(600)',
    )
    root = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_STUDY, str(notebook), str(root)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    pids = root / "pids.txt"
    try:
        deadline = time.time() + 300
        while not (pids.exists() and pids.read_text()) and time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
        papermill, kernel = map(int, pids.read_text().split())
        assert psutil.Process(papermill).cmdline()[1:3] == ["-m", "ftlkit.study.papermill_engine"]
        proc.kill()
        proc.wait()

        def alive(pid):
            try:
                return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
            except psutil.NoSuchProcess:
                return False

        deadline = time.time() + 60  # papermill dies at once, its kernel within its parent poller's second
        while (alive(papermill) or alive(kernel)) and time.time() < deadline:
            time.sleep(0.2)
        assert not alive(papermill) and not alive(kernel)
    finally:
        proc.kill()
        for pid in map(int, pids.read_text().split()) if pids.exists() and pids.read_text() else []:
            with contextlib.suppress(psutil.NoSuchProcess):
                psutil.Process(pid).kill()
