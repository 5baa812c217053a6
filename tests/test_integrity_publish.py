"""Integrity (issue 45), publishing: a study published into itself, over another study's run or removing files its
manifest does not list is refused untouched (docs/reliability.md names these tests)."""

import json
import shutil

from test_integrity import BAD_INPUT, published  # noqa: F401 (fixtures)

from ftlkit.__main__ import main
from ftlkit.study import publish

from test_reliability import SMALL, SMALL_CLI, Crash, crashed_run, folder_state, reference  # noqa: F401

# ---------------------------------------------------------------- 1. data loss


def test_publish_into_the_study_itself_inside_it_or_above_it_is_refused_untouched(smoke_source, tmp_path, capsys):
    study_dir = tmp_path / "study"
    shutil.copytree(smoke_source, study_dir / "source")
    before = folder_state(study_dir)
    for to, where in (
        (study_dir, "is the study folder itself"),
        (study_dir / "pub", f"lies inside the study folder {study_dir}"),
        (tmp_path, f"holds the study folder {study_dir}"),
    ):
        assert main(["publish", "--study", str(study_dir), "--to", str(to)]) == BAD_INPUT
        assert capsys.readouterr().err == (
            f"error: to: the results folder {to} {where}; publish into a folder "
            f"apart from the study, e.g. results/<profile>\n"
        )
        assert folder_state(study_dir) == before  # every checkpoint and episode still there
    assert main(["evaluate", "--run", str(study_dir / "source"), "--episodes", "1"]) == 0


def test_publish_over_another_studys_run_folder_is_refused_untouched(smoke_source, tmp_path, capsys):
    study_dir, other = tmp_path / "study", tmp_path / "other"
    for folder in (study_dir, other):
        shutil.copytree(smoke_source, folder / "source")
    before = folder_state(other)
    assert main(["publish", "--study", str(study_dir), "--to", str(other)]) == BAD_INPUT
    assert capsys.readouterr().err == (
        f"error: to: {other / 'source'} holds a run folder of a study (checkpoint.pt, "
        f"episodes), not a published run; publish into a results folder apart from "
        f"the study\n"
    )
    assert folder_state(other, leave_out={"study.lock"}) == before


def test_publish_removes_only_files_that_an_earlier_manifest_lists(published, smoke_source):
    old_gif = published / "videos" / "old.gif"
    old_gif.parent.mkdir(exist_ok=True)
    old_gif.write_bytes(b"GIF89a")
    publish.write_manifest(published)  # an earlier publish that wrote old.gif
    (published / "notes.txt").write_text("mine")  # a file that no publish wrote
    publish.publish_run(smoke_source, published)
    assert not old_gif.exists() and (published / "notes.txt").read_text() == "mine"
    files = json.loads((published / "manifest.json").read_text())["files"]
    assert "notes.txt" not in files and {"params.yaml", "eval.csv", "weights.pt", "done"} <= set(files)
    assert publish.is_published(published)


def test_a_study_whose_results_folder_is_its_own_says_what_is_wrong(tmp_path, capsys):
    root = tmp_path / "study"
    for results, where in ((root, "is the study folder itself"), (root / "results", "lies inside the study folder")):
        assert main(["study", "--profile", "smoke", "--out", str(root), "--results", str(results)]) == BAD_INPUT
        err = capsys.readouterr().err
        assert err.startswith(f"error: results: the results folder {results} {where}") and err.count("\n") == 1, err
    assert not root.exists()
