"""The notebooks executed by papermill at smoke scale, asserting on the run folders they write.

Every notebook runs with its kernel in notebooks/, as JupyterLab starts it; the source run is
given its folder and profile as paths relative to the project root. The report is run over
synthetic run folders whose table values are known by hand.
"""

import ast
import inspect
import os
import subprocess
import sys
from pathlib import Path

import nbformat
import numpy as np
import pandas as pd
import papermill
import pytest
import yaml
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager

from ftlkit import paper, study
from ftlkit.study import papermill_engine
from ftlkit.training.experiment import transfer_run

from conftest import FAST

FOLDER = study.REPO / "notebooks"
NOTEBOOKS = sorted(FOLDER.glob("*.ipynb"))


def execute(name, output, **parameters):
    """The notebook executed as JupyterLab runs it: the kernel's working directory is notebooks/."""
    return papermill.execute_notebook(
        str(FOLDER / name),
        str(output),
        parameters=parameters,
        kernel_name=study.KERNEL,
        engine_name=papermill_engine.ENGINE,
        progress_bar=False,
        cwd=str(FOLDER),
    )


# ---------------------------------------------------------------- the committed notebooks


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_committed_notebooks_are_clean_and_declare_their_parameters(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert all(c.outputs == [] and c.execution_count is None for c in code), "clear the outputs before committing"
    (cell,) = [c for c in code if "parameters" in c.metadata.get("tags", [])]
    annotated = [n.target.id for n in ast.parse(cell.source).body if isinstance(n, ast.AnnAssign)]
    inspected = papermill.inspect_notebook(str(path))
    assert list(inspected) == annotated  # papermill --help-notebook lists every parameter
    assert all(p["help"] for p in inspected.values()), "every parameter needs a comment"
    assert code.index(cell) == 1 and "_before = set(globals())" in code[0].source
    assert "nb.parameters(globals(), _before)" in code[2].source
    paths = [name for name, p in inspected.items() if p["inferred_type_name"] in ("path", "Optional[path]")]
    assert paths and "A relative path is relative to the project root" in cell.source
    assert set(paths) <= set(study.PATH_PARAMETERS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_a_notebook_uses_only_the_public_notebook_api(path):
    """From ftlkit a notebook imports ftlkit.notebook (as nb) and ftlkit.analysis, nothing else, and every nb.X it
    uses is in ftlkit.notebook.__all__ (the study's executor and the training code stay behind it)."""
    from ftlkit import notebook

    tree = ast.parse("\n".join(c.source for c in nbformat.read(path, as_version=4).cells if c.cell_type == "code"))
    imported = {
        (n.module or "") + ":" + ",".join(a.name for a in n.names)
        for n in ast.walk(tree)
        if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("ftlkit")
    }
    imported |= {
        a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names if a.name.startswith("ftlkit")
    }
    assert imported <= {"ftlkit:notebook", "ftlkit:analysis"}
    used = {
        n.attr
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "nb"
    }
    assert used and used <= set(notebook.__all__)
    assert all(getattr(notebook, name) is not None for name in used)


def test_the_notebook_api_imports_neither_torch_nor_papermill_until_asked():
    code = (
        "import sys, ftlkit.notebook as nb; print(sorted({m for m in sys.modules} & {'torch', 'papermill', "
        "'ftlkit.training.experiment'}), nb.run_study.__module__, nb.train_run.__module__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["[]", "ftlkit.study.runner", "ftlkit.training.experiment"]


def parameter_defaults(name):
    """The literal defaults of a notebook's parameters cell, by parameter name."""
    (cell,) = [
        c for c in nbformat.read(FOLDER / name, as_version=4).cells if "parameters" in c.metadata.get("tags", [])
    ]
    return {n.target.id: ast.literal_eval(n.value) for n in ast.parse(cell.source).body if isinstance(n, ast.AnnAssign)}


def test_the_notebooks_literal_defaults_are_the_papers_facts():
    """papermill needs literals in a parameters cell: each equals its one home in ftlkit.paper (and the
    transfer notebook's the defaults of transfer_run, which it calls)."""
    transfer, ablation, report = map(
        parameter_defaults, ("02_transfer.ipynb", "03_omega_ablation.ipynb", "04_report.ipynb")
    )
    assert transfer["omega"] == report["omega"] == paper.HEADLINE_OMEGA
    assert ablation["omegas"] == list(paper.OMEGAS) and ablation["seeds"] == list(range(paper.SEEDS))
    assert ablation["final_window"] == report["final_window"] == paper.FINAL_WINDOW
    defaults = inspect.signature(transfer_run).parameters
    assert (transfer["omega"], transfer["plan"]) == (defaults["omega"].default, defaults["plan"].default)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_a_notebook_opens_with_the_kernel_of_this_interpreter(path):
    """JupyterLab started from the venv opens the notebook with the venv's kernel, no kernel to pick."""
    name = nbformat.read(path, as_version=4).metadata.kernelspec.name
    assert name == study.KERNEL and name in KernelSpecManager().find_kernel_specs()
    assert KernelManager(kernel_name=name).format_kernel_cmd()[0] == sys.executable


# ---------------------------------------------------------------- source and transfer at smoke scale


@pytest.fixture(scope="module")
def source_notebook(tmp_path_factory):
    """01_source on two tasks: the executed notebook and its run folder, both paths given relative to the
    project root (against the kernel's notebooks/ they would name other places)."""
    folder = tmp_path_factory.mktemp("nb")
    execute(
        "01_source.ipynb",
        folder / "source.ipynb",
        tasks=["hopper", "invertedpendulum"],
        steps=400,
        profile="params/smoke.yaml",
        out=os.path.relpath(folder / "source", study.REPO),
        overrides=FAST,
        progress=False,
    )
    return folder


@pytest.fixture(scope="module")
def source(source_notebook):
    return source_notebook / "source"


@pytest.mark.slow
def test_source_notebook_says_how_02_takes_its_run(source_notebook):
    nb = nbformat.read(source_notebook / "source.ipynb", as_version=4)
    (last,) = nb.cells[-1].outputs
    assert "is a source run: transfer it with (in notebooks/) papermill 02_transfer.ipynb" in last["text"]


@pytest.mark.slow
def test_source_notebook_writes_a_source_run(source):
    params = yaml.safe_load((source / "params.yaml").read_text())
    assert (params["kind"], params["tasks"], params["steps"]) == ("source", ["hopper", "invertedpendulum"], 400)
    ev = pd.read_csv(source / "eval.csv")
    assert set(ev["task"]) == {"hopper", "invertedpendulum"} and ev["step"].max() >= 400
    assert (ev.groupby("task").size() == ev["step"].nunique()).all()  # every evaluation covers both tasks
    assert (source / "done").exists()


@pytest.mark.slow
def test_transfer_notebook_from_the_source(source, tmp_path):
    out = tmp_path / "transfer"
    execute(
        "02_transfer.ipynb",
        tmp_path / "transfer.ipynb",
        source=str(source),
        target="walker2d",
        omega=0.3,
        profile="smoke",
        steps=400,
        out=str(out),
        overrides=FAST,
        progress=False,
    )
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert (params["kind"], params["omega"], params["source_tasks"]) == (
        "transfer",
        0.3,
        ["hopper", "invertedpendulum"],
    )
    audit = pd.read_csv(out / "transfer.csv")
    assert set(audit.loc[audit["treatment"] == "fractional", "omega"]) == {0.3}
    ev = pd.read_csv(out / "eval.csv")
    assert set(ev["task"]) == {"walker2d"} and ev["step"].max() >= 400 and (out / "done").exists()


@pytest.mark.slow
def test_the_same_transfer_again_says_it_is_complete(source, tmp_path):
    out = tmp_path / "transfer"
    arguments = dict(
        source=str(source),
        target="walker2d",
        omega=0.2,
        profile="smoke",
        steps=200,
        out=str(out),
        overrides=FAST,
        progress=False,
    )
    execute("02_transfer.ipynb", tmp_path / "first.ipynb", **arguments)
    before = (out / "eval.csv").read_bytes()
    nb = execute("02_transfer.ipynb", tmp_path / "again.ipynb", **arguments)
    assert "complete (200 environment steps); nothing to do" in outputs_text(nb)
    assert (out / "eval.csv").read_bytes() == before


def test_the_default_run_folders_are_named_after_their_parameters(tmp_path):
    source = tmp_path / "source_halfcheetah+hopper_s0"
    folders = {
        study.transfer_run_folder(source, "walker2d", omega, seed, plan)
        for omega in (0.2, 0.3, 0.5)
        for seed in (0, 1)
        for plan in ("paper", "dynamics")
    }
    assert len(folders) == 12 and {f.parent for f in folders} == {study.REPO / "outputs" / "notebooks"}
    assert (
        study.transfer_run_folder(source, "walker2d", 0.3, 1, "paper").name
        == "transfer_walker2d_from_source_halfcheetah+hopper_s0_w0.3_s1"
    )
    assert study.source_run_folder(["halfcheetah", "hopper"], 2).name == "source_halfcheetah+hopper_s2"
    assert study.source_run_folder(["walker2d"], 0).name == "baseline_walker2d_s0"
    assert (parameter_defaults("01_source.ipynb")["out"], parameter_defaults("02_transfer.ipynb")["out"]) == (
        None,
        None,
    )
    assert parameter_defaults("02_transfer.ipynb")["source"] == study.SMOKE_SOURCE


def outputs_text(nb):
    return "".join(
        o.get("text", "") + o.get("data", {}).get("text/plain", "")
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.outputs
    )


@pytest.mark.parametrize(
    "notebook, parameters, message",
    [
        ("02_transfer.ipynb", {"omega": 1.5}, "omega: must be a number in \\[0, 1\\]; got 1.5"),
        ("02_transfer.ipynb", {"omega": -1}, "omega: must be a number in \\[0, 1\\]; got -1"),
        ("02_transfer.ipynb", {"omega": "abc"}, "omega: expected a number; got 'abc'"),
        (
            "02_transfer.ipynb",
            {"source": "outputs/no_such_source"},
            "source: outputs/no_such_source is not a run folder yet; make it first with papermill 01_source.ipynb "
            "source.ipynb -p out outputs/no_such_source",
        ),
        ("01_source.ipynb", {"overrides": {"bogus_key": 1}}, "unknown config key 'bogus_key'"),
        ("01_source.ipynb", {"ometa": 0.3}, "unknown notebook parameter.*ometa"),
    ],
)
def test_a_bad_parameter_fails_the_notebook_with_one_line_naming_it(source, tmp_path, notebook, parameters, message):
    out = tmp_path / "run"
    with pytest.raises(papermill.PapermillExecutionError, match=message) as failure:
        execute(
            notebook,
            tmp_path / "bad.ipynb",
            **{"source": str(source), "out": str(out), "overrides": FAST, **parameters}
            if notebook.startswith("02")
            else {"out": str(out), **parameters},
        )
    (line,) = failure.value.traceback  # one line, no traceback: as the command line reports it
    assert line.startswith("error: ")
    assert not out.exists()  # refused before anything was written


def test_papermills_command_line_ends_in_the_one_line_alone(tmp_path):
    """The design card's command with a bad omega, from notebooks/ (docs/notebooks.md), through ftlkit's papermill
    plugin: the one line, no traceback of papermill's or ftlkit's, no kernel warning about TCP, exit status 1."""
    result = subprocess.run(
        [
            str(Path(sys.executable).parent / "papermill"),
            "--no-progress-bar",
            "02_transfer.ipynb",
            str(tmp_path / "out.ipynb"),
            "-p",
            "omega",
            "abc",
        ],
        cwd=FOLDER,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and lines[-1] == "error: omega: expected a number; got 'abc'", result.stderr
    assert "Traceback" not in result.stderr and "PapermillExecutionError" not in result.stderr
    assert "without encryption" not in result.stderr  # the kernel on Unix sockets


def test_papermill_loads_the_plugin_and_makes_its_engine_the_default():
    """pyproject.toml's entry point names the engine (a rename must move it too: papermill fails at its start
    on an entry point whose module is gone, docs/studies.md), and papermill's default is that engine."""
    from importlib.metadata import entry_points

    from papermill.engines import papermill_engines

    (entry,) = [e for e in entry_points(group="papermill.engine") if e.value.startswith("ftlkit.")]
    assert entry.load() is papermill_engine.UnixSocketEngine and entry.name == papermill_engine.ENGINE
    assert papermill_engines.get_engine(None) is papermill_engine.UnixSocketEngine


def test_the_plugin_keeps_a_crash_a_traceback():
    """Only the kernel's one `error:` line is shortened; any other failure of a cell is papermill's as before."""
    fault = papermill.PapermillExecutionError(0, 1, "", "ConfigError", "omega: bad", ["error: omega: bad"])
    crash = papermill.PapermillExecutionError(0, 1, "", "KeyError", "'x'", ["Traceback ...", "KeyError: 'x'"])
    assert papermill_engine.is_one_line_fault(fault) and not papermill_engine.is_one_line_fault(crash)
    assert not papermill_engine.is_one_line_fault(KeyError("x"))


# ---------------------------------------------------------------- report and ablation on known data

STEPS = [200, 400, 600]
BASELINE = [0, 0, 30]  # + 10 x seed; transfers add 100 (omega 0.2) or 50 (omega 0.0)
GRID = {
    "smoke": {
        "targets": {"walker2d": [["halfcheetah", "hopper"]]},
        "omegas": [0.2, 0.0],
        "seeds": [0, 1],
        "source_seed": 0,
        "source_steps": 600,
        "target_steps": 600,
        "baseline": True,
    }
}


def write_synthetic_run(root, run, source_tasks):
    """A complete run folder of `run`: evaluations a few steps past each boundary, 2 episodes at return ± 1."""
    folder = root / run.out
    folder.mkdir(parents=True)
    params = {
        "kind": run.kind,
        "tasks": list(run.tasks),
        "seed": run.seed,
        "steps": run.steps,
        "omega": run.omega,
        "plan": run.plan,
        "source": run.parameters.get("source"),
        "profile": "smoke",
        "eval_every": 200,
        "source_tasks": source_tasks if run.kind == "transfer" else None,
    }
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    shift = {None: 0, 0.2: 100, 0.0: 50}[run.omega] + 10 * run.seed
    rows = [
        {"step": step + 7 * run.seed, "task": task, "episode": ep, "return": r + shift + 2 * ep - 1, "length": 9}
        for step, r in zip(STEPS, BASELINE)
        for task in run.tasks
        for ep in (0, 1)
    ]  # as training writes it
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    (folder / "done").touch()


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    """The smoke grid's run folders with returns known by hand; the runs."""
    root = tmp_path_factory.mktemp("synthetic")
    runs = study.expand(GRID, "smoke")
    for run in runs[:-1]:
        write_synthetic_run(root, run, ["halfcheetah", "hopper"])
    return root, runs


def table(root, name, **where):
    frame = pd.read_csv(root / "tables" / f"{name}.csv")
    mask = np.logical_and.reduce([frame[k] == v for k, v in where.items()])
    (row,) = frame[mask].to_dict("records")
    return row


def test_report_tables_are_known_by_hand(synthetic):
    root, _ = synthetic
    execute("04_report.ipynb", root / "report.ipynb", root=str(root), final_window=200, n_boot=200)
    # baseline per seed: overall (0+0+30)/3 = 10 and 20, final (last 200 steps: the last evaluation) 30 and 40
    base = table(root, "overall_omega0.2", target="walker2d", column="Baseline")
    assert (base["mean"], base["n_seeds"]) == (15, 2) and base["std"] == pytest.approx(np.std([10, 20], ddof=1))
    assert table(root, "overall_omega0.2", target="walker2d", column="2 Tasks")["mean"] == 115
    assert table(root, "final_omega0.2", target="walker2d", column="2 Tasks")["mean"] == 135
    assert table(root, "overall_omega0.0", target="walker2d", column="2 Tasks")["mean"] == 65
    assert table(root, "final_omega0.0", target="walker2d", column="Baseline")["mean"] == 35
    assert table(root, "sweep_walker2d_overall", omega=0.2, column="2 Tasks")["mean"] == 115
    metrics = table(root, "transfer_metrics", label="transfer ω=0.2 (2 tasks)")
    # jumpstart: first evaluations (100 + 110) / 2 minus the baseline's (0 + 10) / 2; AUC of seed 0:
    # trapezoids over [200, 400, 600] of [100, 100, 130] / 400 = 107.5, seed 1: 117.5
    assert (metrics["jumpstart"], metrics["auc"], metrics["final"]) == pytest.approx((100, 112.5, 135))
    paper = table(root, "paper_overall_omega0.2", target="walker2d", column="2 Tasks")
    assert (paper["ours_mean"], paper["paper_mean"]) == (115, 1009) and "budgets differ" in paper["note"]
    assert (root / "figures" / "learning_curves.png").stat().st_size > 10_000


def test_omega_ablation_collects_existing_runs(synthetic, tmp_path):
    root, runs = synthetic
    nb = execute(
        "03_omega_ablation.ipynb",
        tmp_path / "ablation.ipynb",
        target="walker2d",
        run=False,
        source_sets=[["halfcheetah", "hopper"]],
        omegas=[0.2, 0.0],
        seeds=[0, 1],
        source_steps=600,
        target_steps=600,
        out=str(root),
        final_window=200,
    )
    text = outputs_text(nb)
    assert f"0 of {len(runs) - 1} runs are not complete" in text
    assert "115 ± 7" in text and "65 ± 7" in text
