"""Tests of ftlkit.study: grids into runs, dependency order, skipping and failures (tiny notebooks)."""

import json
import os
import subprocess
import sys
from collections import Counter

import pandas as pd
import pytest
import yaml

from ftlkit import paper, study
from ftlkit.__main__ import main
from ftlkit.config import read_yaml

from conftest import tiny_notebook, write_sweep_run


def smoke_section(**changes):
    section = {
        "targets": {"walker2d": [["halfcheetah", "hopper"]]},
        "omegas": [0.2, 0.0],
        "seeds": [0, 1],
        "source_seed": 0,
        "source_steps": 600,
        "target_steps": 600,
        "baseline": True,
    }
    return {"smoke": {**section, **changes}}


# ---------------------------------------------------------------- grids


def test_the_grids_paper_section_holds_the_papers_facts():
    section = read_yaml(study.GRID, "grid")["paper"]
    assert {k: section[k] for k in paper.grid_section()} == paper.grid_section()


def test_every_grid_section_reports_the_papers_headline_omega():
    for name, section in read_yaml(study.GRID, "grid").items():
        assert section["report"]["omega"] == paper.HEADLINE_OMEGA and paper.HEADLINE_OMEGA in section["omegas"], name


def test_paper_grid_is_the_appendix():
    runs = study.expand(study.GRID, "paper")
    assert Counter(r.kind for r in runs) == {"source": 16, "baseline": 18, "transfer": 324, "report": 1}
    by_name = {r.name: r for r in runs}
    for target, order in paper.SOURCE_SETS.items():
        transfers = [r for r in runs if r.kind == "transfer" and r.tasks == (target,)]
        assert len(transfers) == 3 * 6 * 3
        assert {frozenset(by_name[r.depends_on[0]].tasks) for r in transfers} == {
            frozenset(order[:n]) for n in (2, 3, 4)
        }
        assert {r.omega for r in transfers} == set(paper.OMEGAS)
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


def test_overrides_and_resources_reach_every_run():
    runs = study.expand(smoke_section(overrides={"threads": 1}, resources={"num_cpus": 2, "num_gpus": 0.5}), "smoke")
    assert all(r.parameters["overrides"] == {"threads": 1} for r in runs if r.kind != "report")
    assert all(r.resources == {"num_cpus": 2, "num_gpus": 0.5} for r in runs if r.kind != "report")
    assert runs[-1].resources == study.REPORT_RESOURCES and "overrides" not in runs[-1].parameters
    paper_runs = study.expand(study.GRID, "paper")
    assert paper_runs[0].resources == {"num_cpus": 4, "num_gpus": "auto"}
    assert study.ray_options(paper_runs[0].resources, {"CPU": 16, "GPU": 1}) == {"num_cpus": 4, "num_gpus": 1}
    assert study.ray_options(paper_runs[0].resources, {"CPU": 16}) == {"num_cpus": 4, "num_gpus": 0}
    assert study.expand(smoke_section(), "smoke")[0].resources == study.DEFAULT_RESOURCES["smoke"]


def test_the_grid_sets_how_many_local_runs_go_at_a_time(tmp_path, monkeypatch, capsys):
    grid = tmp_path / "grid.yaml"
    grid.write_text(yaml.safe_dump({"smoke": smoke_section(max_parallel=3)["smoke"]}))
    seen = []
    monkeypatch.setattr(study, "run_study", lambda runs, root, max_parallel, *rest: seen.append(max_parallel) or {})
    assert main(["sweep", str(grid), "--profile", "smoke", "--out", str(tmp_path / "s")]) == 0
    assert main(["sweep", str(grid), "--profile", "smoke", "--out", str(tmp_path / "s"), "--max-parallel", "1"]) == 0
    assert main(["sweep", str(grid), "--profile", "smoke", "--out", str(tmp_path / "s"), "--backend", "ray"]) == 0
    assert seen == [3, 1, None]
    assert main(["sweep", str(grid), "--profile", "smoke", "--dry-run"]) == 0
    assert "with 3 runs at a time" in capsys.readouterr().out


def test_the_dry_run_imports_neither_torch_nor_pybullet():
    code = (
        "import sys; from ftlkit.__main__ import main; code = main(['study', '--profile', 'smoke', '--dry-run']); "
        "print(code, sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'pybullet'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "0 []"


def test_dry_run_prices_the_runs_from_the_benchmark_or_the_table(tmp_path):
    runs = study.expand(study.GRID, "paper")
    text = study.describe(runs, max_parallel=8)
    rate = study.HOURS_PER_1E6_STEPS["paper"]
    assert "assumed: no --bench FILE given" in text and f"{374 * rate:,.1f} run-hours" in text
    assert f"the longest dependency chain: {3 * rate:,.1f} hours" in text  # a 2e6 source, then a 1e6 transfer
    assert "with 8 runs at a time: at least" in text
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"profile": "paper", "device": "NVIDIA H100", "hours_per_1e6_steps": 2.0}))
    rows = {r["kind"]: r for r in study.estimate(runs, bench)}
    assert (rows["source"]["hours"], rows["transfer"]["hours"]) == (64.0, 648.0)
    text = study.describe(runs, bench)
    assert f"measured: the benchmark {bench}, profile paper on NVIDIA H100" in text and "748.0 run-hours" in text
    bench.write_text(json.dumps({"profile": "paper"}))
    with pytest.raises(ValueError, match="bench: .* has no positive hours_per_1e6_steps"):
        study.estimate(runs, bench)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"omegaz": [0.2]}, "unknown key.*omegaz"),
        ({"resources": {"num_cpus": 0}}, "resources: num_cpus must be a number > 0"),
        ({"resources": {"num_gpus": "all"}}, "resources: num_gpus must be a number >= 0 or 'auto'"),
        ({"resources": {"memory": 4}}, "resources: unknown key.*memory"),
        ({"overrides": {"batchsize": 3}}, "unknown config key 'batchsize'"),
        ({"omegas": [0.2, 1.5]}, "omegas"),
        ({"seeds": [0, -1]}, "seeds"),
        ({"targets": {"walker2d": [["halfcheetah", "hoper"]]}}, "hoper"),
        ({"source_steps": 0}, "steps"),
        ({"max_parallel": 0}, "max_parallel must be an integer >= 1"),
    ],
)
def test_bad_grids_are_refused_naming_the_key(changes, message):
    with pytest.raises(ValueError, match=message):
        study.expand(smoke_section(**changes), "smoke")


def test_unknown_grid_section():
    with pytest.raises(ValueError, match="profile.*allowed: smoke"):
        study.expand(smoke_section(), "paper")


def test_notebook_parameters_are_converted_and_checked():
    declared = {"omega": float, "steps": "Optional[int]", "tasks": list, "overrides": dict}
    ns = {
        "study": None,
        "__annotations__": declared,
        "_i3": "",
        "omega": 1,
        "steps": 2e6,
        "tasks": "hopper, ant",
        "overrides": '{"batch_size": 16}',
    }
    p = study.notebook_parameters(ns, before={"study"})
    assert (p.omega, p.steps, p.tasks, p.overrides) == (1.0, 2_000_000, ["hopper", "ant"], {"batch_size": 16})
    assert study.notebook_parameters({**ns, "steps": None}, {"study"}).steps is None
    with pytest.raises(ValueError, match="unknown notebook parameter.*ometa"):
        study.notebook_parameters({**ns, "ometa": 0.3}, {"study"})
    with pytest.raises(ValueError, match="omega: expected a number"):
        study.notebook_parameters({**ns, "omega": "high"}, {"study"})
    with pytest.raises(ValueError, match="omega: a value is required"):
        study.notebook_parameters({**ns, "omega": None}, {"study"})


def test_notebook_paths_are_relative_to_the_project_root(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a kernel's working directory other than the repository
    declared = {"out": "path", "source": "Optional[path]", "profile": "profile"}
    ns = {"__annotations__": declared, "out": "outputs/x", "source": str(tmp_path), "profile": "params/smoke.yaml"}
    p = study.notebook_parameters(ns, before=set())
    assert (p.out, p.source, p.profile) == (study.REPO / "outputs/x", tmp_path, str(study.REPO / "params/smoke.yaml"))
    assert study.notebook_parameters({**ns, "source": None, "profile": "cpu"}, set()).profile == "cpu"
    with pytest.raises(ValueError, match="out: expected a path; got 3"):
        study.notebook_parameters({**ns, "out": 3}, set())


def test_a_run_gets_absolute_paths_below_the_study_folder_where_it_is_now(tmp_path):
    """Run specs keep their paths relative to the study folder: a moved folder runs where it is."""
    runs = study.expand(smoke_section(), "smoke")
    transfer, report = next(r for r in runs if r.kind == "transfer"), runs[-1]
    for root in (tmp_path / "study", tmp_path / "moved"):
        args = study.notebook_arguments(transfer, root)
        assert (args["out"], args["source"]) == (str(root / transfer.out), str(root / runs[0].out))
        assert study.notebook_arguments(report, root)["root"] == str(root)
        assert {k: v for k, v in args.items() if k not in study.PATH_PARAMETERS} == {
            k: v for k, v in transfer.parameters.items() if k not in study.PATH_PARAMETERS
        }
    assert transfer.parameters["out"] == transfer.name  # the spec itself is unchanged


# ---------------------------------------------------------------- execution (tiny notebooks)


@pytest.fixture
def tiny(tmp_path):
    """A notebook that appends its `out` (relative to the study folder, its cwd) to order.txt there, then
    fails or marks done."""
    return tiny_notebook(
        tmp_path / "tiny.ipynb",
        'out: str = "."\nfail: bool = False',
        "import os\nfrom pathlib import Path\n"
        'with open("order.txt", "a") as f:\n    f.write(os.path.relpath(out) + "\\n")\n'
        'if fail:\n    raise RuntimeError("planned failure")\n'
        'Path(out, "done").touch()',
    )


def tiny_run(notebook, name, depends_on=(), kind="source", fail=False):
    out = "." if kind == "report" else name
    return study.RunSpec(
        name, kind, (), None, None, 0, 1, tuple(depends_on), str(notebook), {"out": out, "fail": fail}, out
    )


@pytest.mark.slow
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


@pytest.mark.slow
def test_a_moved_study_folder_resumes_and_reports_where_it_is(tmp_path, tiny):
    runs = [tiny_run(tiny, "a"), tiny_run(tiny, "b", ["a"]), tiny_run(tiny, "report", ["a", "b"], "report")]
    study.run_study(runs, tmp_path / "study")
    moved = tmp_path / "moved"
    (tmp_path / "study").rename(moved)
    (moved / "b" / "done").unlink()  # b not finished when the folder moved
    assert study.run_study(runs, moved) == {"a": "skipped", "b": "done", "report": "done"}
    assert (moved / "order.txt").read_text().split() == ["a", "b", ".", "b", "."]  # each below moved/
    assert (moved / "b" / "done").exists() and study.is_up_to_date(runs[-1], moved, {r.name: r for r in runs})


def test_a_failed_run_is_retried_reported_and_stops_only_its_dependents(tmp_path, tiny, capsys):
    root = tmp_path / "study"
    runs = [
        tiny_run(tiny, "bad", fail=True),
        tiny_run(tiny, "after_bad", ["bad"]),
        tiny_run(tiny, "good"),
        tiny_run(tiny, "report", ["bad", "after_bad", "good"], "report"),
    ]
    status = study.run_study(runs, root, max_parallel=2, retries=1)
    assert status == {"bad": "failed", "after_bad": "blocked", "good": "done", "report": "blocked"}
    log = (root / "bad" / "log.txt").read_text()
    assert log.count("== bad: attempt") == 2 and "planned failure" in log
    printed = capsys.readouterr()
    assert f"FAILED bad after 2 attempt(s): folder {root / 'bad'}, log {root / 'bad' / 'log.txt'}" in printed.out
    assert "BLOCKED after_bad: it depends on bad" in printed.out
    assert "BLOCKED report: it depends on bad, after_bad" in printed.out


@pytest.mark.slow
def test_the_ray_backend_starts_a_local_instance_and_shuts_it_down(tmp_path, tiny, monkeypatch):
    import ray

    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    root = tmp_path / "study"
    runs = [
        tiny_run(tiny, "b", ["a"]),
        tiny_run(tiny, "a"),
        tiny_run(tiny, "c", ["b"], fail=True),
        tiny_run(tiny, "d", ["c"]),
    ]
    assert study.run_study(runs, root, retries=0, backend="ray") == {
        "a": "done",
        "b": "done",
        "c": "failed",
        "d": "blocked",
    }
    assert (root / "order.txt").read_text().split() == ["a", "b", "c"] and not ray.is_initialized()


def test_bad_studies_are_refused(tiny, tmp_path):
    with pytest.raises(ValueError, match="'nowhere', which is not in the study"):
        study.run_study([tiny_run(tiny, "a", ["nowhere"])], tmp_path)
    with pytest.raises(ValueError, match="cycle"):
        study.run_study([tiny_run(tiny, "a", ["b"]), tiny_run(tiny, "b", ["a"])], tmp_path)
    with pytest.raises(ValueError, match="backend: 'spark' is not available; allowed: local, ray"):
        study.run_study([tiny_run(tiny, "a")], tmp_path, backend="spark")
    with pytest.raises(ValueError, match="address: only the ray backend"):
        study.run_study([tiny_run(tiny, "a")], tmp_path, address="auto")
    with pytest.raises(ValueError, match="max_parallel: must be at least 1"):
        study.run_study([tiny_run(tiny, "a")], tmp_path, max_parallel=0)


# ---------------------------------------------------------------- the report over a sweep's folder


@pytest.mark.slow
def test_the_report_renders_the_paper_tables_from_a_sweep_folder(tmp_path):
    section = {
        **study.load_grid(study.GRID, "paper"),
        "omegas": [0.0, 0.2, 0.4],
        "seeds": [0, 1],
        "source_steps": 600,
        "target_steps": 600,
        "report": {"final_window": 200, "n_boot": 100},
    }
    runs = study.expand({"paper": section}, "paper")
    by_name = {r.name: r for r in runs}
    offsets = {target: 10_000 * i for i, target in enumerate(paper.SOURCE_SETS)}
    root = tmp_path / "sweep"
    for run in runs[:-1]:
        write_sweep_run(root, run, by_name, offsets)
    report = runs[-1]
    assert study.execute_run(report, root, retries=0) and study.is_up_to_date(report, root, by_name)

    def read(name):
        return pd.read_csv(root / "tables" / f"{name}.csv")

    columns = {"2 Tasks", "3 Tasks", "4 Tasks", "Baseline"}
    for name in ("overall_omega0.2", "final_omega0.2", "overall_omega0.0", "final_omega0.0"):
        table = read(name)
        assert set(zip(table["target"], table["column"])) == {(t, c) for t in paper.SOURCE_SETS for c in columns}
        assert (table["n_seeds"] == 2).all()
    cell = read("overall_omega0.2").set_index(["target", "column"]).loc[("hopper", "3 Tasks")]
    # 10,000 + 300 + 200 + mean over seeds 0, 1 (5) + mean over steps 200, 400, 600 (40)
    assert cell["mean"] == pytest.approx(10_545)
    final = read("final_omega0.0").set_index(["target", "column"]).loc[("ant", "Baseline")]
    assert final["mean"] == pytest.approx(50_000 + 5 + 60)  # the last 200 steps: the evaluation at 600
    for target in paper.SOURCE_SETS:
        sweep = read(f"sweep_{target}_overall")
        transfers = sweep[sweep["column"] != "Baseline"]
        assert set(zip(transfers["omega"], transfers["column"])) == {
            (w, c) for w in (0.0, 0.2, 0.4) for c in columns - {"Baseline"}
        }
    for name in (
        "overall_omega0.2",
        "final_omega0.0",
        "sweep_halfcheetah",
        "sweep_hopper",
        "sweep_inverteddoublependulum",
    ):
        compared = read(f"paper_{name}")
        ours = compared.dropna(subset=["ours_mean"])
        assert len(ours) == (24 if name.startswith(("overall", "final")) else 3 * 3 + 1)
        assert ours["paper_mean"].notna().all()
    html = (root / "report.html").read_text()
    assert all(text in html for text in ("4 Tasks", "inverteddoublependulum", "sweep_ant_overall"))
