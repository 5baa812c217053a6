import os
import shutil

# The suite runs on the CPU, also on a GPU machine: `device: auto` would otherwise put the
# exact-equality tests on CUDA. Set before torch looks for a device; subprocesses inherit it.
os.environ["CUDA_VISIBLE_DEVICES"] = ""
if os.environ.get("PYTEST_XDIST_WORKER"):
    # One of several pytest-xdist workers: one thread each (and for its subprocesses), so that the
    # workers do not oversubscribe the cores (OpenMP threads that wait on each other spin).
    os.environ["OMP_NUM_THREADS"] = "1"

import nbformat  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402
from PIL import Image  # noqa: E402

from ftlkit.training.experiment import train_run  # noqa: E402

FAST = {"parallel": False, "threads": 1}
# They start local Ray instances: one at a time on a machine.
RAY_FILES = {"test_study.py", "test_sweep_ray.py", "test_ray_guard.py"}


def assert_same_picture(today, published, name: str) -> None:
    """Two PNGs (paths or files) show the same picture: the same size, and at most 0.1% of the pixels
    differ by more than a shade. Pixels, not bytes: a value's last bits may differ between CPUs' kernels
    and move an antialiased edge by a shade, while a changed label, line or point changes far more."""
    a, b = (np.asarray(Image.open(png).convert("RGB"), np.int16) for png in (today, published))
    assert a.shape == b.shape, f"{name}: {a.shape} against the published {b.shape}"
    differing = (np.abs(a - b).max(axis=-1) > 8).mean()
    assert differing <= 1e-3, f"{name}: {differing:.2%} of the pixels differ"


def pytest_collection_modifyitems(items):
    """For pytest-xdist's `--dist loadgroup` (README's command): a file's tests run on one worker,
    where its module fixtures are built once, and the files that start Ray on the same worker."""
    for item in items:
        name = item.path.name
        item.add_marker(pytest.mark.xdist_group("ray" if name in RAY_FILES else name))


@pytest.fixture(scope="session")
def smoke_source(tmp_path_factory):
    """A finished two-task smoke source run (in-process environments)."""
    out = tmp_path_factory.mktemp("runs") / "source"
    train_run(out, "smoke", ["hopper", "invertedpendulum"], seed=0, overrides={**FAST, "steps": 400}, progress=False)
    return out


def published_transfer(transfer, source, root):
    """A transfer and its source laid out as a published study holds them: the source beside the transfer,
    which names it by its folder's name (ftlkit.study.publish.portable_params) and keeps no checkpoint.pt,
    init.pt, transferred.pt, videos or replay."""
    from ftlkit.study.publish import portable_params
    from ftlkit.training.run_files import read_params

    shutil.copytree(source, root / source.name, ignore=shutil.ignore_patterns("episodes", "videos"))
    published = root / transfer.name
    shutil.copytree(
        transfer,
        published,
        ignore=shutil.ignore_patterns("checkpoint*", "init.pt", "transferred.pt", "videos", "episodes"),
    )
    (published / "params.yaml").write_text(yaml.safe_dump(portable_params(read_params(transfer)), sort_keys=False))
    return published


def write_final_eval(folder, task, dreamer, random):
    """A published learning-check run: its final.csv (the policy's and a random policy's returns) and sessions.csv."""
    folder.mkdir(parents=True)
    rows = [
        {"task": task, "policy": policy, "episode": k, "return": r}
        for policy, returns in (("dreamer", dreamer), ("random", random))
        for k, r in enumerate(returns)
    ]
    pd.DataFrame(rows).to_csv(folder / "final.csv", index=False)
    (folder / "sessions.csv").write_text("code,cpu,precision\nabc1234,AMD EPYC,float32\n")


def tiny_notebook(path, parameters: str, body: str):
    """A two-cell notebook for the study runner's tests: a parameters cell, then `body`."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbformat.v4.new_code_cell(parameters, metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell(body),
    ]
    nbformat.write(nb, path)
    return path


def write_sweep_run(root, run, by_name, offsets):
    """A complete run folder as a sweep leaves it; return = target offset + 100 x sources + 1000 x omega
    + 10 x seed + step / 10, at three evaluations."""
    folder = root / run.out
    folder.mkdir(parents=True)
    source = by_name[run.depends_on[0]] if run.kind == "transfer" else None
    params = {
        "kind": run.kind,
        "tasks": list(run.tasks),
        "seed": run.seed,
        "steps": run.steps,
        "omega": run.omega,
        "plan": run.plan,
        "source": run.parameters.get("source"),
        "profile": "paper",
        "eval_every": 200,
        "source_tasks": list(source.tasks) if source else None,
    }
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    level = offsets.get(run.tasks[0], 0) + (100 * len(source.tasks) + 1000 * run.omega if source else 0)
    rows = [
        {"step": step, "task": task, "episode": 0, "return": level + 10 * run.seed + step / 10, "length": 9}
        for task in run.tasks
        for step in (200, 400, 600)
    ]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    for name in ("done", "notebook.ipynb", "log.txt"):
        (folder / name).touch()
