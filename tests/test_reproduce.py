"""python -m ftlkit reproduce: a run trained again from its own params.yaml, its eval.csv compared row by row."""

import shutil

import pytest
import yaml

from ftlkit.__main__ import main
from ftlkit.training.experiment import transfer_run
from ftlkit.training.run_files import EVAL_FILE

from conftest import FAST, published_transfer


def test_a_source_reruns_identical_in_full_and_in_a_prefix(smoke_source, tmp_path, capsys):
    assert main(["reproduce", str(smoke_source), "--out", str(tmp_path / "full")]) == 0
    assert "IDENTICAL" in capsys.readouterr().out
    assert (tmp_path / "full" / EVAL_FILE).read_bytes() == (smoke_source / EVAL_FILE).read_bytes()
    assert main(["reproduce", str(smoke_source), "--until", "200", "--out", str(tmp_path / "prefix")]) == 0
    out = capsys.readouterr().out
    assert "IDENTICAL" in out and "more in the run" in out
    assert yaml.safe_load((tmp_path / "prefix" / "params.yaml").read_text())["steps"] == 200


def test_a_published_transfer_reruns_from_its_published_source(smoke_source, tmp_path, capsys):
    transfer = transfer_run(
        tmp_path / "made" / "transfer",
        smoke_source,
        "walker2d",
        0.3,
        profile="smoke",
        overrides={**FAST, "steps": 200},
        progress=False,
    )
    published = published_transfer(transfer.path, smoke_source, tmp_path / "results")
    assert main(["reproduce", str(published), "--out", str(tmp_path / "again")]) == 0
    assert "IDENTICAL" in capsys.readouterr().out


def test_a_changed_row_is_named_and_so_is_other_code(smoke_source, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(smoke_source, run, ignore=shutil.ignore_patterns("episodes", "checkpoint*", "tensorboard"))
    rows = (run / EVAL_FILE).read_text().splitlines()
    rows[2] = rows[2].replace(",", ",9", 3)
    (run / EVAL_FILE).write_text("\n".join(rows) + "\n")
    sessions = (run / "sessions.csv").read_text().splitlines()
    (run / "sessions.csv").write_text(
        "\n".join([sessions[0]] + [s.replace("cpu,float32", "cpu,bfloat16") for s in sessions[1:]]) + "\n"
    )
    with pytest.warns(UserWarning, match="precision: the run bfloat16, here float32"):
        assert main(["reproduce", str(run), "--until", "200", "--out", str(tmp_path / "again")]) == 1
    out = capsys.readouterr().out
    assert "DIFFERS at row 2 of eval.csv" in out and rows[2] in out


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--until", "0"], "until: must be a multiple of eval_every"),
        (["--until", "401"], "until: must be a multiple of eval_every"),
        (["--until", "300"], "until: must be a multiple of eval_every \\(200\\) in \\[1, 400\\]"),
    ],
)
def test_bad_input_is_one_line(smoke_source, tmp_path, capsys, arguments, message):
    assert main(["reproduce", str(smoke_source), *arguments, "--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err.startswith("error: until:") and not (tmp_path / "x").exists()


def test_a_folder_without_a_run_is_refused(tmp_path, capsys):
    assert main(["reproduce", str(tmp_path)]) == 2
    assert "has no params.yaml" in capsys.readouterr().err
