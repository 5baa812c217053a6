"""The run folder's contract (ftlkit.training.run_files): each name in one place, docs/runs.md's table made from it."""

from __future__ import annotations

from ftlkit.config import KEYS, make_config
from ftlkit.training import run_files


def test_runs_md_shows_the_run_folder_as_run_files_describes_it():
    text = run_files.DOC.read_text()
    assert text == run_files.with_file_table(text), "regenerate it: python -m ftlkit.training.run_files"


def test_every_file_of_a_run_folder_has_its_row():
    names = {value for name, value in vars(run_files).items() if name.endswith(("_FILE", "_DIR"))}
    names -= {run_files.STUDY_LOCK_FILE}  # a study's or results folder's, not a run's
    assert {name.rstrip("/") for name in run_files.FILES} == names
    table = run_files.file_table()
    assert all(f"    DIR/{name} " in table for name in run_files.FILES)
    assert ",".join(run_files.EVAL_COLUMNS) in table and ", ".join(run_files.DERIVED_KEYS) in table


def test_params_yaml_adds_the_derived_keys_and_reads_back_as_the_config():
    cfg = make_config("smoke", {"tasks": ["walker2d"], "source": "/s", "plan": "paper", "omega": 0.2})
    params = run_files.resolved_params(cfg, ["hopper", "ant"], "source")
    assert run_files.DERIVED_KEYS == ("kind", "source_tasks", "source_kind")
    assert list(params) == [*KEYS, *run_files.DERIVED_KEYS] and params["kind"] == "transfer"
    assert run_files.params_config(params) == cfg


def test_a_run_set_and_a_study_count_their_outcomes_alike():
    from ftlkit.investigations.jobs import status_line

    S = run_files.RunStatus
    status = {"a": S.DONE, "b": S.SKIPPED, "c": S.SKIPPED, "d": S.FAILED, "e": S.BLOCKED}
    assert run_files.tally(status) == {"done": 1, "skipped": 2, "failed": 1}
    assert status_line("plateau", status) == "plateau: 1 done, 2 skipped, 1 failed"
