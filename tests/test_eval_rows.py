"""Integrity (issue 45), eval.csv's rows: a duplicated, reordered or off-schedule evaluation row is refused naming the
file and line, also in a published study; every published study verifies (docs/reliability.md names these tests)."""

import shutil

import pandas as pd
import pytest
import yaml

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.analysis import load_evals
from ftlkit.analysis.load import check_schedule, read_eval_csv
from ftlkit.errors import EXIT_CODES, ConfigError, CorruptFileError
from ftlkit.study import publish
from ftlkit.training.run_files import check_manifest, has_manifest, is_complete, read_params

from test_reliability import SMALL, SMALL_CLI, Crash, crashed_run, folder_state, reference  # noqa: F401

BAD_INPUT, CORRUPT = EXIT_CODES[ConfigError], EXIT_CODES[CorruptFileError]


# ---------------------------------------------------------------- 4. eval.csv rows: duplicates, order, schedule


def baseline(tmp_path, eval_every=100, steps=300, episodes=2, at=(0, 100, 200, 300)):
    """A complete baseline folder whose eval.csv follows its params' schedule (eval_episodes per step)."""
    folder = tmp_path / "baseline"
    folder.mkdir()
    params = {
        "kind": "baseline",
        "tasks": ["hopper"],
        "seed": 0,
        "steps": steps,
        "eval_every": eval_every,
        "eval_episodes": episodes,
    }
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    rows = [
        {"step": s, "task": "hopper", "episode": k, "return": 10.0 + s + k, "length": 50} for s in at for k in range(2)
    ]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    (folder / "done").touch()
    return folder


def test_a_duplicated_evaluation_row_is_refused_naming_the_file_and_line(tmp_path):
    folder = baseline(tmp_path)
    assert load_evals(tmp_path)["return"].tolist() == [10.5, 110.5, 210.5, 310.5]
    eval_csv = folder / "eval.csv"
    eval_csv.write_text(eval_csv.read_text() + "300,hopper,1,9999,50\n")
    with pytest.raises(
        CorruptFileError,
        match=rf"^{eval_csv}, line 10: step 300, task hopper, episode 1 repeats "
        rf"line 9: a duplicated evaluation row$",
    ):
        load_evals(tmp_path)


def test_evaluation_steps_going_backwards_are_refused(tmp_path):
    eval_csv = baseline(tmp_path) / "eval.csv"
    lines = eval_csv.read_text().splitlines(keepends=True)
    eval_csv.write_text("".join(lines[:5] + lines[7:9] + lines[5:7]))  # 0, 100, 300, 200
    with pytest.raises(
        CorruptFileError,
        match=rf"^{eval_csv}, line 8: step 200 of hopper after its step 300: the "
        rf"evaluation steps go backwards$",
    ):
        load_evals(tmp_path)


@pytest.mark.parametrize(
    "folder, message",
    [
        (
            dict(eval_every=200),
            r"evaluations at steps 0 and 100, in one interval of its params.yaml's eval_every \(200\)",
        ),
        (
            dict(steps=200),
            "an evaluation at step 300 after the one at 200, which reached the budget of its params.yaml "
            r"\(steps 200\)",
        ),
        (
            dict(steps=400),
            r"the run is complete but its last evaluation is at step 300, before the budget of its "
            r"params.yaml \(steps 400\)",
        ),
        (dict(episodes=3), r"step 0: 2 evaluation episode\(s\) of hopper, where its params.yaml asks 3"),
    ],
)
def test_evaluations_off_the_params_schedule_are_refused(tmp_path, folder, message):
    eval_csv = baseline(tmp_path, **folder) / "eval.csv"
    with pytest.raises(CorruptFileError, match=rf"^{eval_csv}: {message}"):
        load_evals(tmp_path)


def test_the_report_and_finding_refuse_a_duplicated_row_of_a_published_study(tmp_path, capsys):
    results = tmp_path / "cpu"
    shutil.copytree(study.REPO / "results" / "cpu", results, ignore=shutil.ignore_patterns("*.lock", "*.gif"))
    for folder in (p.parent for p in results.rglob("manifest.json")):
        publish.write_manifest(folder)  # the videos left out of the copy
    run = results / "baseline_invertedpendulum_s0"
    lines = (run / "eval.csv").read_text().splitlines(keepends=True)
    (run / "eval.csv").write_text("".join(lines + [lines[-1].replace(lines[-1].split(",")[3], "9999")]))
    publish.write_manifest(run)  # sealed so: only the row is wrong
    line = (
        f"error: {run / 'eval.csv'}, line {len(lines) + 1}: step {lines[-1].split(',')[0]}, task "
        f"{lines[-1].split(',')[1]}, episode {lines[-1].split(',')[2]} repeats line {len(lines)}: a duplicated "
        f"evaluation row\n"
    )
    assert main(["finding", "--root", str(results)]) == CORRUPT
    assert capsys.readouterr().err == line
    assert main(["report", "--profile", "cpu", "--root", str(results)]) == CORRUPT
    assert capsys.readouterr().err == line


def test_every_published_study_verifies():
    """Every run of results/ matches its manifest and its eval.csv passes the loader's checks. A study whose
    lock names a holder is being published now: only its runs with a manifest (published whole) are read,
    and nothing is written there."""
    studies = sorted(p for p in (study.REPO / "results").iterdir() if p.is_dir())
    for results in studies:
        lock = results / "study.lock"
        writing = lock.exists() and lock.read_text().strip() != ""
        folders = [p.parent for p in results.rglob("params.yaml")]
        assert writing or all(has_manifest(f) for f in folders), results
        for folder in (f for f in folders if has_manifest(f)):
            check_manifest(folder)
            episodes = read_eval_csv(folder / "eval.csv")
            check_schedule(episodes, read_params(folder), folder / "eval.csv", is_complete(folder))
    for name in ("cpu", "cpu-halfcheetah", "evidence", "plateau"):  # the finished studies, every run published
        assert list((study.REPO / "results" / name).rglob("manifest.json")), name
