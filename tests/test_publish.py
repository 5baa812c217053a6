"""Publishing a study into results/: light files only, a source's weights, and a runner that
continues from the published runs; the manifest that a published run must match, and the faults of
the publish path."""

import builtins
import errno
import hashlib
import json
import os
import re
import shutil

import pandas as pd
import pytest
import torch
import yaml

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.analysis import load_evals, load_runs
from ftlkit.errors import EXIT_CODES, ConfigError, CorruptFileError, DiskFullError
from ftlkit.study import publish
from ftlkit.study.runner import from_published
from ftlkit.training import video
from ftlkit.training.experiment import transfer_run
from ftlkit.training.provenance import SESSION_COLUMNS
from ftlkit.training.run_files import read_params

from conftest import FAST, tiny_notebook, write_sweep_run


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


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
    transfer_run(
        out, dest, "walker2d", omega=0.2, profile="smoke", seed=0, overrides={**FAST, "steps": 200}, progress=False
    )
    transferred = torch.load(out / "transferred.pt", weights_only=True)
    assert torch.equal(transferred["encoder.convs.0.weight"], weights["encoder.convs.0.weight"])


def test_an_incomplete_run_is_not_published(smoke_source, tmp_path):
    partial = tmp_path / "study" / "partial"
    partial.mkdir(parents=True)
    (partial / "params.yaml").write_bytes((smoke_source / "params.yaml").read_bytes())
    with pytest.raises(ConfigError, match="not complete"):
        publish.publish_run(partial, tmp_path / "results" / "partial")
    assert publish.publish_study(partial.parent, tmp_path / "results") == []


@pytest.fixture
def tiny(tmp_path):
    """A notebook that logs its `out` to order.txt (in its working folder) and leaves a complete baseline run."""
    return tiny_notebook(
        tmp_path / "tiny.ipynb",
        'out: str = "."\nroot: str = "."',
        "import os\nfrom pathlib import Path\n"
        'with open("order.txt", "a") as f:\n    f.write(os.path.relpath(out) + "\\n")\n'
        'Path(out, "params.yaml").write_text("kind: baseline\\n")\n'
        'Path(out, "eval.csv").write_text("step,task,episode,return,length\\n")\n'
        'Path(out, "done").touch()',
    )


def tiny_run(notebook, name, depends_on=(), kind="baseline"):
    out = "." if kind == "report" else name
    parameters = {"root": "."} if kind == "report" else {"out": out}
    return study.RunSpec(name, kind, (), None, None, 0, 1, tuple(depends_on), str(notebook), parameters, out)


def test_the_study_runner_continues_from_the_published_runs(tmp_path, tiny):
    root, results = tmp_path / "study", tmp_path / "results"
    (results / "a").mkdir(parents=True)
    (results / "a" / "params.yaml").write_text(yaml.safe_dump({"kind": "baseline"}))
    (results / "a" / "done").touch()
    publish.write_manifest(results / "a")  # published on another machine
    runs = [tiny_run(tiny, "a"), tiny_run(tiny, "b", ["a"]), tiny_run(tiny, "report", ["a", "b"], "report")]
    status = study.run_study(runs, root, results=results)
    assert status == {"a": "skipped", "b": "done", "report": "done"}
    assert (root / "order.txt").read_text().split() == ["b"]  # only what was missing ran
    assert publish.is_published(results / "b")  # published as it completed
    assert (results / "report.html").exists() and not (root / "report.html").exists()
    assert set(study.run_study(runs, root, results=results).values()) == {"skipped"}


def test_a_run_that_failed_to_publish_is_published_by_the_next_study(tmp_path, tiny, monkeypatch, capsys):
    root, results = tmp_path / "study", tmp_path / "results"
    runs = [tiny_run(tiny, name) for name in "abc"] + [tiny_run(tiny, "report", ["a", "b", "c"], "report")]
    real_fsync = os.fsync

    def full(fd):  # the results disk is full when b is published
        if os.readlink(f"/proc/self/fd/{fd}").startswith(str(results / "b")):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(DiskFullError, match=rf"{results / 'b'} is not published .*; the study started no run after it"):
        study.run_study(runs, root, results=results)
    monkeypatch.undo()
    assert (root / "order.txt").read_text().split() == ["a", "b"]  # c never started
    assert publish.is_published(results / "a") and not publish.is_published(results / "b")
    status = study.run_study(runs, root, results=results)
    assert status == {"a": "skipped", "b": "skipped", "c": "done", "report": "done"}
    assert publish.is_published(results / "b") and f"published b (complete in {root}" in capsys.readouterr().out


def test_a_failed_report_names_its_log_in_the_results_folder(tmp_path, tiny, capsys):
    root, results = tmp_path / "study", tmp_path / "results"
    failing = tiny_notebook(tmp_path / "failing.ipynb", 'root: str = "."', 'raise RuntimeError("planned failure")')
    runs = [tiny_run(tiny, "a"), tiny_run(failing, "report", ["a"], "report")]
    assert study.run_study(runs, root, results=results, retries=0) == {"a": "done", "report": "failed"}
    out = capsys.readouterr().out
    assert f"FAILED report after 1 attempt(s): folder {results}, log {results / 'report.log'}" in out
    assert "planned failure" in out


def test_a_transfer_starts_from_a_source_published_elsewhere(tmp_path):
    runs = study.expand(study.GRID, "smoke")
    source = next(r for r in runs if r.kind == "source")
    results = tmp_path / "results"
    (results / source.out).mkdir(parents=True)
    (results / source.out / "params.yaml").write_text("kind: source\n")
    (results / source.out / "done").touch()
    publish.write_manifest(results / source.out)
    by_name = {r.name: r for r in runs}
    moved = [from_published(r, by_name, tmp_path / "study", results) for r in runs]
    transfers = [r for r in moved if r.kind == "transfer"]
    assert transfers and all(r.parameters["source"] == str(results / source.out) for r in transfers)
    report = next(r for r in moved if r.kind == "report")
    assert study.notebook_arguments(report, results)["root"] == str(results.resolve())  # run in the results folder


# ---------------------------------------------------------------- a published study that verifies (issue 28)


def text_files(folder):
    return {p: p.read_text(errors="replace") for p in folder.rglob("*") if p.suffix in (".yaml", ".ipynb", ".html")}


def test_a_published_run_verifies_its_manifest_and_holds_no_absolute_path(smoke_source, tmp_path):
    study_dir, results = tmp_path / "study", tmp_path / "results"
    shutil.copytree(smoke_source, study_dir / "source")
    transfer_run(
        study_dir / "transfer",
        study_dir / "source",
        "walker2d",
        omega=0.2,
        profile="smoke",
        seed=0,
        overrides={**FAST, "steps": 200},
        progress=False,
    )
    assert main(["publish", "--study", str(study_dir), "--to", str(results)]) == 0
    for name in ("source", "transfer"):
        manifest = json.loads((results / name / "manifest.json").read_text())["files"]
        files = {p.relative_to(results / name).as_posix() for p in (results / name).rglob("*") if p.is_file()}
        assert set(manifest) == files - {"manifest.json"}
        assert manifest["eval.csv"]["size"] == (results / name / "eval.csv").stat().st_size
        assert publish.is_published(results / name)
    assert read_params(results / "transfer")["source"] == "source"  # the published source, beside it
    for path, text in text_files(results).items():
        assert str(tmp_path) not in text and str(study.REPO) not in text, path
    # a study of these runs skips both, its comparison of their params included
    eval_csv = results / "transfer" / "eval.csv"
    data = bytearray(eval_csv.read_bytes())
    data[-3] = ord("7") if data[-3] != ord("7") else ord("8")  # one byte of the last return
    eval_csv.write_bytes(bytes(data))
    with pytest.raises(
        CorruptFileError,
        match=rf"{eval_csv.parent}: eval.csv does not match the run's manifest.json: "
        rf"sha256 [0-9a-f]{{64}} expected, {sha256(eval_csv)} found",
    ):
        publish.is_published(results / "transfer")


def test_an_interrupted_publish_leaves_no_manifest_and_publish_again_completes_it(
    smoke_source, tmp_path, monkeypatch, capsys
):
    study_dir, results = tmp_path / "study", tmp_path / "results"
    shutil.copytree(smoke_source, study_dir / "source")
    real_fsync = os.fsync

    def full(fd):  # the results disk is full when train.csv is written
        if os.readlink(f"/proc/self/fd/{fd}").startswith(str(results / "source" / "train.csv")):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", full)
    args = ["publish", "--study", str(study_dir), "--to", str(results)]
    assert main(args) == EXIT_CODES[DiskFullError]
    err = capsys.readouterr().err
    assert err == (
        f"error: could not write {results / 'source' / 'train.csv'}: no space left on the device; "
        f"{results / 'source'} is not published (it has no manifest.json): the next study run with these "
        f"results, or python -m ftlkit publish, publishes it again once there is space\n"
    )
    assert not (results / "source" / "done").exists() and not publish.is_published(results / "source")
    assert not list(results.rglob("*.tmp"))
    monkeypatch.undo()
    assert main(args) == 0 and publish.is_published(results / "source")


def test_a_read_only_target_and_a_corrupt_source_are_one_line_each(smoke_source, tmp_path, monkeypatch, capsys):
    study_dir, results = tmp_path / "study", tmp_path / "results"
    shutil.copytree(smoke_source, study_dir / "source")
    args = ["publish", "--study", str(study_dir), "--to", str(results)]
    real_open = builtins.open

    def read_only(path, mode="r", *rest, **kwargs):  # as a read-only mount answers a write
        if str(path).startswith(str(results / "source")) and set(mode) & set("wax+"):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, mode, *rest, **kwargs)

    monkeypatch.setattr(builtins, "open", read_only)
    assert main(args) == EXIT_CODES[ConfigError]
    assert capsys.readouterr().err.startswith(
        f"error: to: cannot write into {results / 'source'} (Read-only file "
        f"system); {results / 'source'} is not published"
    )
    monkeypatch.undo()
    checkpoint = study_dir / "source" / "checkpoint.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])
    assert main(args) == EXIT_CODES[CorruptFileError]
    err = capsys.readouterr().err
    assert err.startswith(f"error: {checkpoint}: corrupt checkpoint") and err.count("\n") == 1
    assert not publish.is_published(results / "source")


def test_a_run_published_before_manifests_gets_one_and_portable_paths(smoke_source, tmp_path):
    results = tmp_path / "results"
    publish.publish_run(smoke_source, results / "source")
    old = results / "source"
    (old / "manifest.json").unlink()
    params = (old / "params.yaml").read_text()
    (old / "params.yaml").write_text(params.replace("source: null", "source: /elsewhere/study/source_x"))
    notebook = {
        "metadata": {
            "papermill": {
                "input_path": "/elsewhere/repo/notebooks/01_source.ipynb",
                "parameters": {"out": "/elsewhere/study/source"},
            }
        },
        "cells": [],
    }
    (old / "notebook.ipynb").write_text(json.dumps(notebook))
    (results / "partial").mkdir()
    (results / "partial" / "params.yaml").write_text("kind: baseline\n")
    with pytest.raises(ConfigError, match=r"partial is not a complete published run: it lacks done, eval.csv"):
        publish.seal_study(results)
    shutil.rmtree(results / "partial")
    assert main(["manifest", "--root", str(results)]) == 0
    assert publish.is_published(old) and read_params(old)["source"] == "source_x"
    assert json.loads((old / "notebook.ipynb").read_text())["metadata"]["papermill"] == {
        "input_path": "notebooks/01_source.ipynb",
        "parameters": {"out": "source"},
    }
    assert publish.seal_study(results) == []  # sealed once


@pytest.mark.parametrize(
    "cut, message",
    [
        (lambda text: text[: text.rindex(",")], "its last line has no line break: the file was cut short"),
        (lambda text: text.rstrip()[: text.rstrip().rindex(",")] + "\n", r"line 4: 4 fields where the header has 5"),
        (lambda text: text.replace(text.splitlines()[2].split(",")[3], "n/a"), r"line 3: return 'n/a' is not a finite"),
    ],
)
def test_a_damaged_eval_csv_is_refused_by_name_not_read(tmp_path, cut, message):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "params.yaml").write_text(
        yaml.safe_dump({"kind": "baseline", "tasks": ["walker2d"], "seed": 0, "steps": 600})
    )
    rows = [{"step": s, "task": "walker2d", "episode": 0, "return": 22.99 + s, "length": 50} for s in (0, 200, 400)]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    (folder / "done").touch()
    assert load_evals(tmp_path)["return"].tolist() == [22.99, 222.99, 422.99]
    (folder / "eval.csv").write_text(cut((folder / "eval.csv").read_text()))
    with pytest.raises(CorruptFileError, match=rf"{folder / 'eval.csv'}.*{message}"):
        load_evals(tmp_path)


def test_a_published_study_needs_every_complete_run_published_whole(tmp_path):
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "params.yaml").write_text(
            yaml.safe_dump({"kind": "baseline", "tasks": ["walker2d"], "seed": 0, "steps": 600})
        )
        (tmp_path / name / "eval.csv").write_text("step,task,episode,return,length\n0,walker2d,0,1.5,50\n")
        (tmp_path / name / "done").touch()
    assert len(load_runs(tmp_path)) == 2  # a study folder: no manifests
    publish.write_manifest(tmp_path / "a")
    with pytest.raises(
        CorruptFileError,
        match=rf"{tmp_path / 'b' / 'manifest.json'}: missing, in a published study.*"
        + re.escape(
            f"publish it again from the study folder that ran it (python "
            f"-m ftlkit publish --study STUDY --to {tmp_path}, STUDY "
            f"apart from it)"
        ),
    ):
        load_runs(tmp_path)


def smoke_study(root):
    """The smoke grid's run folders as a study leaves them (the params that the grid asks, a source's
    checkpoint to publish), and a grid file whose report is quick."""
    section = {**study.load_grid(study.GRID, "smoke"), "report": {"omega": 0.2, "final_window": 200, "n_boot": 100}}
    grid = root.parent / "grid.yaml"
    grid.write_text(yaml.safe_dump({"smoke": section}))
    runs = study.expand(grid, "smoke")
    by_name = {r.name: r for r in runs}
    for run in runs[:-1]:
        write_sweep_run(root, run, by_name, {})
        (root / run.out / "params.yaml").write_text(yaml.safe_dump(study.runner.asked_params(run, by_name)))
        (root / run.out / "notebook.ipynb").unlink()
    source = root / runs[0].out
    torch.save(
        {"agent": {"w": torch.ones(2)}, "optimizers": {}, "counters": {"step": 600}, "rng": {}, "episodes": []},
        source / "checkpoint.pt",
    )
    return grid, runs


@pytest.mark.slow
def test_a_published_study_end_to_end_publish_corrupt_one_byte_and_the_report_refuses_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(video, "PUBLISH_SEEDS", ())  # the source's checkpoint is a stand-in: nothing to film
    root, results = tmp_path / "study", tmp_path / "results"
    grid, runs = smoke_study(root)
    assert main(["publish", "--study", str(root), "--to", str(results)]) == 0
    report = ["report", "--profile", "smoke", "--root", str(results), "--grid", str(grid)]
    assert main(report) == 0 and (results / "report.html").exists()
    for path, text in text_files(results).items():
        assert str(tmp_path) not in text and str(study.REPO) not in text, path
    capsys.readouterr()
    victim = results / runs[3].out / "eval.csv"
    data = bytearray(victim.read_bytes())
    data[-5] ^= 1  # one byte of the last row: one digit for another
    victim.write_bytes(bytes(data))
    line = f"error: {victim.parent}: eval.csv does not match the run's manifest.json: sha256 "
    assert main(report) == EXIT_CODES[CorruptFileError]
    err = capsys.readouterr().err
    assert err.startswith(line) and err.count("\n") == 1, err
    assert main(["publish", "--study", str(root), "--to", str(results)]) == EXIT_CODES[CorruptFileError]
    assert capsys.readouterr().err.startswith(line)
    with pytest.raises(CorruptFileError, match=re.escape(f"{victim.parent}: eval.csv does not match")):
        study.run_study(runs, root, results=results)
