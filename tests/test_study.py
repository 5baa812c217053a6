"""Tests of ftlkit.study: grids into runs, dependency order, skipping and failures (tiny notebooks)."""
import json
import os
from collections import Counter

import nbformat
import pytest

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.analysis import PAPER_SOURCE_SETS


def smoke_section(**changes):
    section = {"targets": {"walker2d": [["halfcheetah", "hopper"]]}, "omegas": [0.2, 0.0], "seeds": [0, 1],
               "source_seed": 0, "source_steps": 600, "target_steps": 600, "baseline": True}
    return {"smoke": {**section, **changes}}


# ---------------------------------------------------------------- grids


def test_paper_grid_is_the_appendix():
    runs = study.expand(study.GRID, "paper")
    assert Counter(r.kind for r in runs) == {"source": 16, "baseline": 18, "transfer": 324, "report": 1}
    by_name = {r.name: r for r in runs}
    for target, order in PAPER_SOURCE_SETS.items():
        transfers = [r for r in runs if r.kind == "transfer" and r.tasks == (target,)]
        assert len(transfers) == 3 * 6 * 3
        assert {frozenset(by_name[r.depends_on[0]].tasks) for r in transfers} == {
            frozenset(order[:n]) for n in (2, 3, 4)}
        assert {r.omega for r in transfers} == set(study.PAPER_OMEGAS)
        assert {(r.seed, r.steps, r.plan) for r in transfers} == {(s, 1_000_000, "paper") for s in (0, 1, 2)}
        baselines = [r for r in runs if r.kind == "baseline" and r.tasks == (target,)]
        assert {(r.seed, r.steps) for r in baselines} == {(s, 1_000_000) for s in (0, 1, 2)}
    sources = [r for r in runs if r.kind == "source"]
    assert all((r.seed, r.steps) == (0, 2_000_000) for r in sources)
    assert len({frozenset(r.tasks) for r in sources}) == len(sources)


def test_a_shared_source_set_is_trained_once():
    runs = study.expand(study.GRID, "paper")
    users = {}
    for run in runs:
        if run.kind == "transfer":
            users.setdefault(run.depends_on[0], set()).add(run.tasks[0])
    assert users["source_halfcheetah+walker2d_s0"] == {"hopper", "ant"}
    assert users["source_hopper+ant+walker2d+invertedpendulum_s0"] == {"halfcheetah", "inverteddoublependulum"}
    assert sum(len(targets) for targets in users.values()) == 18


def test_runs_come_in_dependency_order_and_the_report_last():
    runs = study.expand(study.GRID, "smoke")
    assert Counter(r.kind for r in runs) == {"source": 1, "baseline": 2, "transfer": 4, "report": 1}
    seen = set()
    for run in runs:
        assert set(run.depends_on) <= seen
        seen.add(run.name)
    report = runs[-1]
    assert report.kind == "report" and set(report.depends_on) == {r.name for r in runs[:-1]}
    assert study.dependency_order(reversed(runs)) == runs
    transfer = next(r for r in runs if r.kind == "transfer")
    assert transfer.parameters["source"] == runs[0].out and transfer.notebook == "notebooks/02_transfer.ipynb"


def test_dry_run_and_json(tmp_path, capsys):
    path = tmp_path / "runs.json"
    assert main(["sweep", str(study.GRID), "--profile", "smoke", "--dry-run", "--json", str(path)]) == 0
    assert "8 runs" in capsys.readouterr().out
    rows = json.loads(path.read_text())
    assert {"name", "kind", "tasks", "omega", "seed", "steps", "depends_on"} <= set(rows[0])
    assert [r["kind"] for r in rows].count("transfer") == 4


@pytest.mark.parametrize("changes, message", [
    ({"omegaz": [0.2]}, "unknown key.*omegaz"),
    ({"omegas": [0.2, 1.5]}, "omegas"),
    ({"seeds": [0, -1]}, "seeds"),
    ({"targets": {"walker2d": [["halfcheetah", "hoper"]]}}, "hoper"),
    ({"source_steps": 0}, "steps"),
])
def test_bad_grids_are_refused_naming_the_key(changes, message):
    with pytest.raises(ValueError, match=message):
        study.expand(smoke_section(**changes), "smoke")


def test_unknown_grid_section():
    with pytest.raises(ValueError, match="profile.*allowed: smoke"):
        study.expand(smoke_section(), "paper")


def test_notebook_parameters_are_converted_and_checked():
    declared = {"omega": float, "steps": "Optional[int]", "tasks": list, "overrides": dict}
    ns = {"study": None, "__annotations__": declared, "_i3": "", "omega": 1, "steps": 2e6,
          "tasks": "hopper, ant", "overrides": '{"batch_size": 16}'}
    p = study.notebook_parameters(ns, before={"study"})
    assert (p.omega, p.steps, p.tasks, p.overrides) == (1.0, 2_000_000, ["hopper", "ant"], {"batch_size": 16})
    assert study.notebook_parameters({**ns, "steps": None}, {"study"}).steps is None
    with pytest.raises(ValueError, match="unknown notebook parameter.*ometa"):
        study.notebook_parameters({**ns, "ometa": 0.3}, {"study"})
    with pytest.raises(ValueError, match="omega: expected a float"):
        study.notebook_parameters({**ns, "omega": "high"}, {"study"})
    with pytest.raises(ValueError, match="omega: a value is required"):
        study.notebook_parameters({**ns, "omega": None}, {"study"})


# ---------------------------------------------------------------- execution (tiny notebooks)


@pytest.fixture
def tiny(tmp_path):
    """A notebook that appends its `out` to order.txt (in the study folder), then fails or marks done."""
    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbformat.v4.new_code_cell('out: str = "."\nfail: bool = False', metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell('from pathlib import Path\n'
                                  'with open("order.txt", "a") as f:\n    f.write(out + "\\n")\n'
                                  'if fail:\n    raise RuntimeError("planned failure")\n'
                                  'Path(out, "done").touch()'),
    ]
    path = tmp_path / "tiny.ipynb"
    nbformat.write(nb, path)
    return path


def tiny_run(notebook, name, depends_on=(), kind="source", fail=False):
    out = "." if kind == "report" else name
    return study.RunSpec(name, kind, (), None, None, 0, 1, tuple(depends_on), str(notebook),
                         {"out": out, "fail": fail}, out)


def test_order_skip_and_report(tmp_path, tiny):
    root = tmp_path / "study"
    runs = [tiny_run(tiny, "b", ["a"]), tiny_run(tiny, "a"), tiny_run(tiny, "report", ["a", "b"], "report")]
    assert study.run_study(runs, root) == {"a": "done", "b": "done", "report": "done"}
    assert (root / "order.txt").read_text().split() == ["a", "b", "."]
    assert (root / "a" / "notebook.ipynb").exists() and "attempt 1 of 2" in (root / "a" / "log.txt").read_text()
    assert (root / "report.ipynb").exists() and "<html" in (root / "report.html").read_text()

    assert set(study.run_study(runs, root).values()) == {"skipped"}  # a second invocation runs nothing
    assert (root / "order.txt").read_text().split() == ["a", "b", "."]

    later = (root / "report.html").stat().st_mtime + 10
    os.utime(root / "a" / "done", (later, later))  # a run finished after the report: render it again
    assert study.run_study(runs, root) == {"a": "skipped", "b": "skipped", "report": "done"}


def test_a_failed_run_is_retried_reported_and_stops_only_its_dependents(tmp_path, tiny, capsys):
    root = tmp_path / "study"
    runs = [tiny_run(tiny, "bad", fail=True), tiny_run(tiny, "after_bad", ["bad"]), tiny_run(tiny, "good"),
            tiny_run(tiny, "report", ["bad", "after_bad", "good"], "report")]
    status = study.run_study(runs, root, max_parallel=2, retries=1)
    assert status == {"bad": "failed", "after_bad": "blocked", "good": "done", "report": "blocked"}
    log = (root / "bad" / "log.txt").read_text()
    assert log.count("== bad: attempt") == 2 and "planned failure" in log
    printed = capsys.readouterr()
    assert f"FAILED bad after 2 attempt(s): folder {root / 'bad'}, log {root / 'bad' / 'log.txt'}" in printed.out
    assert "BLOCKED after_bad: it depends on bad" in printed.out
    assert "BLOCKED report: it depends on bad, after_bad" in printed.out


def test_bad_studies_are_refused(tiny, tmp_path):
    with pytest.raises(ValueError, match="'nowhere', which is not in the study"):
        study.run_study([tiny_run(tiny, "a", ["nowhere"])], tmp_path)
    with pytest.raises(ValueError, match="cycle"):
        study.run_study([tiny_run(tiny, "a", ["b"]), tiny_run(tiny, "b", ["a"])], tmp_path)
    with pytest.raises(ValueError, match="backend: 'ray' is not available; allowed: local"):
        study.run_study([tiny_run(tiny, "a")], tmp_path, backend="ray")
