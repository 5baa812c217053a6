"""Hand-made run folders whose answers are known by hand, for the tests of ftlkit.analysis; the fixtures
`root` (a study root of such runs) and `evals` (its evaluations), imported by each test module."""

import matplotlib
import numpy as np
import pandas as pd
import pytest
import yaml

from ftlkit import analysis as A

matplotlib.use("Agg")  # before any pyplot import

STEPS = [10_000, 20_000, 30_000, 40_000, 50_000]
BUDGET = 50_000
WINDOW = 20_000  # final window: steps 40k and 50k
SHAPE = [0, 0, 0, 0, 40]  # a non-linear curve, so that AUC (5) differs from the mean (8)


def write_run(
    root, name, kind, tasks, seed, returns, omega=None, source_tasks=None, done=True, plan=None, omega_dynamics=None
):
    """A run folder as the training code writes it; each step has 2 episodes at return ± 1."""
    folder = root / name
    folder.mkdir(parents=True)
    transfer = kind == "transfer"
    params = {
        "kind": kind,
        "tasks": tasks,
        "seed": seed,
        "steps": BUDGET,
        "omega": omega,
        "omega_dynamics": omega_dynamics,
        "plan": (plan or "paper") if transfer else None,
        "source": str(root / "source") if transfer else None,
        "source_tasks": source_tasks,
        "profile": "test",
    }
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    rows = [  # as an evaluation writes them: every task's episodes at a step, then the next step
        {"step": step, "task": task, "episode": ep, "return": r + (2 * ep - 1), "length": 1000}
        for step, r in zip(STEPS, returns)
        for task in tasks
        for ep in (0, 1)
    ]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    if done:
        (folder / "done").touch()
    return folder


@pytest.fixture
def root(tmp_path):
    """hopper: 3 baseline seeds, 3 transfer seeds at omega 0.2 and 0.0 (2 sources); halfcheetah: 2 baselines."""
    sources = ["halfcheetah", "walker2d"]
    for seed in range(3):
        base = [r + 10 * seed for r in SHAPE]  # overall 8/18/28, final 20/30/40, AUC 5/15/25
        write_run(tmp_path, f"baseline/hopper/s{seed}", "baseline", ["hopper"], seed, base)
        write_run(
            tmp_path,
            f"transfer/w0.2/hopper/s{seed}",
            "transfer",
            ["hopper"],
            seed,
            [r + 100 for r in base],
            omega=0.2,
            source_tasks=sources,
        )
        write_run(
            tmp_path,
            f"transfer/w0.0/hopper/s{seed}",
            "transfer",
            ["hopper"],
            seed,
            [r + 50 for r in base],
            omega=0.0,
            source_tasks=sources,
        )
    # an unfinished transfer seed with huge returns: must not count by default
    write_run(
        tmp_path,
        "transfer/w0.2/hopper/s3",
        "transfer",
        ["hopper"],
        3,
        [1000] * 5,
        omega=0.2,
        source_tasks=sources,
        done=False,
    )
    for seed, value in enumerate([5, 15]):
        write_run(tmp_path, f"baseline/halfcheetah/s{seed}", "baseline", ["halfcheetah"], seed, [value] * 5)
    write_run(tmp_path, "source", "source", sources, 0, [1, 2, 3, 4, 5])
    return tmp_path


@pytest.fixture
def evals(root):
    return A.load_evals(root)


def cell(numeric, **where):
    """The single row of a long table matching where."""
    mask = np.logical_and.reduce([numeric[k] == v for k, v in where.items()])
    (index,) = np.flatnonzero(mask)
    return numeric.iloc[index]
