"""python -m ftlkit reproduce: a run trained again from its own params.yaml, its eval.csv compared row by row."""

import argparse
import shutil
import sys

import pytest
import yaml

from ftlkit.__main__ import main
from ftlkit.errors import RunWarning
from ftlkit.study import reproduce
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


# ---------------------------------------------------------------- --isa: the published studies' AVX2 limits


def without_limits(monkeypatch):
    from ftlkit import cpu

    for key in cpu.ISA_LIMITS["avx2"]:
        monkeypatch.delenv(key, raising=False)


def test_isa_reruns_reproduce_in_a_process_under_the_limits(smoke_source, tmp_path, monkeypatch):
    from ftlkit import cpu

    without_limits(monkeypatch)
    calls = []
    monkeypatch.setattr(cpu, "run_limited", lambda isa, command: calls.append((isa, command)) or 1)
    out = tmp_path / "again"
    assert main(["reproduce", str(smoke_source), "--until", "200", "--out", str(out), "--isa", "avx2"]) == 1
    assert calls == [
        (
            "avx2",
            [
                sys.executable,
                "-m",
                "ftlkit",
                "reproduce",
                str(smoke_source),
                "--until",
                "200",
                "--out",
                str(out),
                "--isa",
                "avx2",
            ],
        )
    ]
    assert not out.exists()


def test_isa_does_not_rerun_a_process_under_the_limits_already(monkeypatch):
    from ftlkit import cpu

    monkeypatch.setattr(cpu, "run_limited", lambda isa, command: pytest.fail("reran"))
    for key, value in cpu.ISA_LIMITS["avx2"].items():
        monkeypatch.setenv(key, value)
    args = argparse.Namespace(run="run", until=None, out=None, isa="avx2")
    assert reproduce.limited_rerun(args) is None
    assert reproduce.limited_rerun(argparse.Namespace(**{**vars(args), "isa": None})) is None


def test_the_limits_reach_the_new_process():
    from ftlkit import cpu

    probe = (
        "import sys; from ftlkit import cpu; import torch; "
        "sys.exit(0 if (cpu.isa_limit(), torch.backends.cpu.get_cpu_capability()) == ('avx2', 'AVX2') else 3)"
    )
    assert cpu.run_limited("avx2", [sys.executable, "-c", probe]) == 0


def test_an_unknown_isa_is_one_line(smoke_source, tmp_path, capsys):
    assert main(["reproduce", str(smoke_source), "--isa", "sse", "--out", str(tmp_path / "x")]) == 2
    assert capsys.readouterr().err == "error: isa: must be one of avx2, avx512; got 'sse'\n"
    assert not (tmp_path / "x").exists()


CPU_FLOAT32 = [{"device": "cpu", "precision": "float32"}] * 2


@pytest.mark.parametrize(
    "recorded, limit, avx512, noted",
    [
        (CPU_FLOAT32, None, True, True),
        (CPU_FLOAT32, "avx2", True, False),  # under the limits already
        (CPU_FLOAT32, None, False, False),  # an AVX2 CPU: its kernels are the limits'
        ([{"device": "cpu", "precision": "bfloat16"}], None, True, False),  # trained on AVX-512-BF16 itself
        ([{"device": "cuda", "precision": "float32"}], None, True, False),
        ([], None, True, False),  # no sessions recorded
    ],
)
def test_isa_note_says_how_to_rerun_a_float32_cpu_run_on_an_avx512_cpu(recorded, limit, avx512, noted):
    note = reproduce.isa_note(recorded, limit, avx512)
    assert (note is not None) == noted
    if noted:
        assert "recorded float32" in note and "--isa avx2" in note
        assert "ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2" in note


def test_reproduce_warns_before_training_where_the_limits_would_matter(smoke_source, tmp_path, monkeypatch):
    import ftlkit.training.train
    from ftlkit import cpu

    without_limits(monkeypatch)
    monkeypatch.setattr(cpu, "has_avx512", lambda: True)

    class Trained(Exception):
        pass

    monkeypatch.setattr(ftlkit.training.train, "train", lambda *args, **kwargs: (_ for _ in ()).throw(Trained()))
    with pytest.warns(RunWarning, match="recorded float32 on the CPU.*rerun with --isa avx2"), pytest.raises(Trained):
        main(["reproduce", str(smoke_source), "--until", "200", "--out", str(tmp_path / "again")])
