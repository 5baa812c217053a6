"""Publishing a study into results/: light files only, a source's weights, and a runner that
continues from the published runs."""
import pandas as pd
import pytest
import torch
import yaml

from ftlkit import publish, study
from ftlkit.errors import ConfigError
from ftlkit.experiment import transfer_run
from ftlkit.provenance import SESSION_COLUMNS
from ftlkit.study.runner import from_published

from conftest import FAST, tiny_notebook


def test_a_complete_run_publishes_its_light_files_and_a_source_its_weights(smoke_source, tmp_path):
    dest = publish.publish_run(smoke_source, tmp_path / "results" / "source")
    names = {p.name for p in dest.iterdir()}
    assert {"params.yaml", "eval.csv", "train.csv", "sessions.csv", "done", "weights.pt"} <= names
    assert not names & {"checkpoint.pt", "episodes", "init.pt", "transferred.pt"}
    weights = torch.load(dest / "weights.pt", weights_only=True)
    agent = torch.load(smoke_source / "checkpoint.pt", weights_only=True)["agent"]
    assert weights.keys() == agent.keys() and all(torch.equal(weights[k], agent[k]) for k in agent)
    sessions = pd.read_csv(dest / "sessions.csv")
    assert list(sessions.columns) == SESSION_COLUMNS and len(sessions) == 1  # one process trained it
    assert sessions["start_step"].item() == 0 and sessions["end_step"].item() >= 400
    assert sessions["precision"].item() == "float32" and sessions["wall_s"].item() > 0
    # a transfer starts from the published source alone (no checkpoint, no replay)
    out = tmp_path / "transfer"
    transfer_run(out, dest, "walker2d", omega=0.2, profile="smoke", seed=0, overrides={**FAST, "steps": 200},
                 progress=False)
    transferred = torch.load(out / "transferred.pt", weights_only=True)
    assert torch.equal(transferred["encoder.convs.0.weight"], weights["encoder.convs.0.weight"])


def test_an_incomplete_run_is_not_published(smoke_source, tmp_path):
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "params.yaml").write_bytes((smoke_source / "params.yaml").read_bytes())
    with pytest.raises(ConfigError, match="not complete"):
        publish.publish_run(partial, tmp_path / "results" / "partial")
    assert publish.publish_study(tmp_path, tmp_path / "results") == []


@pytest.fixture
def tiny(tmp_path):
    """A notebook that logs its `out` to order.txt (in its working folder) and leaves a complete baseline run."""
    return tiny_notebook(tmp_path / "tiny.ipynb", 'out: str = "."\nroot: str = "."',
                         'import os\nfrom pathlib import Path\n'
                         'with open("order.txt", "a") as f:\n    f.write(os.path.relpath(out) + "\\n")\n'
                         'Path(out, "params.yaml").write_text("kind: baseline\\n")\n'
                         'Path(out, "eval.csv").write_text("step,task,episode,return,length\\n")\n'
                         'Path(out, "done").touch()')


def tiny_run(notebook, name, depends_on=(), kind="baseline"):
    out = "." if kind == "report" else name
    parameters = {"root": "."} if kind == "report" else {"out": out}
    return study.RunSpec(name, kind, (), None, None, 0, 1, tuple(depends_on), str(notebook), parameters, out)


def test_the_study_runner_continues_from_the_published_runs(tmp_path, tiny):
    root, results = tmp_path / "study", tmp_path / "results"
    (results / "a").mkdir(parents=True)
    (results / "a" / "params.yaml").write_text(yaml.safe_dump({"kind": "baseline"}))
    (results / "a" / "done").touch()  # published on another machine
    runs = [tiny_run(tiny, "a"), tiny_run(tiny, "b", ["a"]), tiny_run(tiny, "report", ["a", "b"], "report")]
    status = study.run_study(runs, root, results=results)
    assert status == {"a": "skipped", "b": "done", "report": "done"}
    assert (root / "order.txt").read_text().split() == ["b"]     # only what was missing ran
    assert publish.is_published(results / "b")                    # published as it completed
    assert (results / "report.html").exists() and not (root / "report.html").exists()
    assert set(study.run_study(runs, root, results=results).values()) == {"skipped"}


def test_a_transfer_starts_from_a_source_published_elsewhere(tmp_path):
    runs = study.expand(study.GRID, "smoke")
    source = next(r for r in runs if r.kind == "source")
    results = tmp_path / "results"
    (results / source.out).mkdir(parents=True)
    (results / source.out / "params.yaml").write_text("kind: source\n")
    (results / source.out / "done").touch()
    by_name = {r.name: r for r in runs}
    moved = [from_published(r, by_name, tmp_path / "study", results) for r in runs]
    transfers = [r for r in moved if r.kind == "transfer"]
    assert transfers and all(r.parameters["source"] == str(results / source.out) for r in transfers)
    report = next(r for r in moved if r.kind == "report")
    assert study.notebook_arguments(report, results)["root"] == str(results.resolve())  # run in the results folder
