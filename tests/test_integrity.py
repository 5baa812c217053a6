"""Integrity (issue 45): nothing a user can type loses a run, and no damaged file is used in silence.
Each test names the fault it probes; docs/reliability.md's table of faults names these tests."""

import builtins
import errno
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings

import pandas as pd
import pytest
import torch
import yaml
from test_eval_rows import baseline

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.errors import EXIT_CODES, NON_FINITE_EXIT_CODE, ConfigError, CorruptFileError, NonFiniteError, RunWarning
from ftlkit.study import publish
from ftlkit.training import run_dir, video
from ftlkit.training.experiment import train_run
from ftlkit.training.run_dir import CHECKPOINT_KEYS, RunDir, safe_load

from test_reliability import SMALL, SMALL_CLI, Crash, crashed_run, folder_state, reference  # noqa: F401

BAD_INPUT, NON_FINITE, CORRUPT = EXIT_CODES[ConfigError], NON_FINITE_EXIT_CODE, EXIT_CODES[CorruptFileError]


def sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def flip_bytes(path, count=64):
    """Flip `count` bytes in the middle of the file (its size unchanged: no truncation to notice)."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def resume(out):
    return train_run(out, "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)


def poison(weights, value=float("nan")):
    """Set the first value of the actor's first weight to `value`; the weight's name."""
    name = next(k for k in weights if k.startswith("actor.") and weights[k].is_floating_point())
    weights[name][(0,) * weights[name].dim()] = value
    return name


def nan_checkpoint(path):
    """Rewrite a checkpoint (of a run written before digests: no digest file) with one NaN in the actor."""
    state = safe_load(path)
    key = poison(state["agent"])
    torch.save(state, path)
    (path.parent / "checkpoint.sha256").unlink(missing_ok=True)
    return key


@pytest.fixture
def published(smoke_source, tmp_path, monkeypatch):
    """The smoke source published into tmp_path/results/source (no videos: quick)."""
    monkeypatch.setattr(video, "PUBLISH_SEEDS", ())
    return publish.publish_run(smoke_source, tmp_path / "results" / "source")


# ---------------------------------------------------------------- 2. published runs read only when they verify


def test_a_changed_published_source_is_refused_by_transfer_and_evaluate(published, tmp_path, capsys):
    weights = published / "weights.pt"
    expected = json.loads((published / "manifest.json").read_text())["files"]["weights.pt"]["sha256"]
    state = torch.load(weights, weights_only=True)
    for name in (k for k in state if k.startswith("reward.")):
        state[name] *= 1000
    torch.save(state, weights)
    line = (
        f"error: {published}: weights.pt does not match the run's manifest.json: sha256 {expected} expected, "
        f"{sha256(weights)} found (damaged or changed after publishing: publish it again, or restore it)\n"
    )
    target = tmp_path / "target"
    args = ["transfer", "--source", str(published), "--target", "walker2d", "--params", "smoke", "--out", str(target)]
    assert main([*args, *SMALL_CLI]) == CORRUPT
    assert capsys.readouterr().err == line and not target.exists()
    assert main(["evaluate", "--run", str(published), "--episodes", "1"]) == CORRUPT
    assert capsys.readouterr().err == line


def test_non_finite_source_weights_are_refused_before_the_target_exists(published, smoke_source, tmp_path, capsys):
    weights = torch.load(published / "weights.pt", weights_only=True)
    poison(weights)
    torch.save(weights, published / "weights.pt")
    publish.write_manifest(published)  # published so: the manifest matches, the weights are not finite
    target = tmp_path / "target"
    args = ["--target", "walker2d", "--params", "smoke", "--out", str(target), *SMALL_CLI]
    assert main(["transfer", "--source", str(published), *args]) == NON_FINITE
    err = capsys.readouterr().err
    assert re.fullmatch(
        rf"error: {published / 'weights.pt'}: the agent's weights hold non-finite values "
        rf"\(\S+ \(1 of \d+ values\)\)\n",
        err,
    ), err
    assert not target.exists()
    source = tmp_path / "source"  # a source run of older code (no digest), its checkpoint not finite
    shutil.copytree(smoke_source, source)
    name = nan_checkpoint(source / "checkpoint.pt")
    assert main(["transfer", "--source", str(source), *args]) == NON_FINITE
    err = capsys.readouterr().err
    assert (
        err.startswith(f"error: {source / 'checkpoint.pt'}: the agent's weights hold non-finite values ({name} (1 of ")
        and err.count("\n") == 1
    ), err
    assert not target.exists()


# ---------------------------------------------------------------- 3. checkpoints: digest, schema, finite weights


def test_every_checkpoint_key_is_one_that_train_writes(smoke_source):
    assert tuple(safe_load(smoke_source / "checkpoint.pt")) == CHECKPOINT_KEYS
    listed = (smoke_source / "checkpoint.sha256").read_text().split()
    assert listed == [
        sha256(smoke_source / "checkpoint.pt"),
        "checkpoint.pt",
        sha256(smoke_source / "checkpoint.prev.pt"),
        "checkpoint.prev.pt",
    ]


def test_flipped_bytes_in_a_checkpoint_fall_back_to_the_previous_one(tmp_path, monkeypatch, reference):
    out = crashed_run(tmp_path / "run", monkeypatch, 3)
    ckpt, prev = out / "checkpoint.pt", out / "checkpoint.prev.pt"
    step = safe_load(prev)["counters"]["step"]
    flip_bytes(ckpt)
    with pytest.warns(
        RunWarning,
        match=rf"{ckpt}: corrupt checkpoint, its sha256 [0-9a-f]{{64}} is not the one "
        rf"written with it .*; resuming from the previous checkpoint {prev}, at "
        rf"environment step {step:,}",
    ):
        resume(out)
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), pd.read_csv(reference / "eval.csv"))


def test_a_weights_file_over_the_checkpoint_falls_back_and_both_bad_is_exit_6(
    tmp_path, monkeypatch, smoke_source, capsys
):
    out = crashed_run(tmp_path / "run", monkeypatch, 3)
    ckpt, prev = out / "checkpoint.pt", out / "checkpoint.prev.pt"
    weights = tmp_path / "weights.pt"
    torch.save(safe_load(smoke_source / "checkpoint.pt")["agent"], weights)
    shutil.copy(weights, ckpt)  # with a digest file: a mismatch
    with pytest.warns(RunWarning, match=rf"{ckpt}: corrupt checkpoint, its sha256 .*resuming from the previous"):
        resume(out)
    out = crashed_run(tmp_path / "old", monkeypatch, 3)
    (out / "checkpoint.sha256").unlink()  # a run of older code: no digest
    shutil.copy(weights, out / "checkpoint.pt")
    with pytest.warns(
        RunWarning,
        match=rf"{out / 'checkpoint.pt'}: not a run's checkpoint, it lacks agent, "
        rf"optimizers, counters, rng, episodes .*resuming from the previous checkpoint",
    ):
        resume(out)
    out = crashed_run(tmp_path / "both", monkeypatch, 3)
    ckpt, prev = out / "checkpoint.pt", out / "checkpoint.prev.pt"
    shutil.copy(weights, ckpt)
    flip_bytes(prev)
    args = ["train", "--params", "smoke", "--tasks", "hopper", "--seed", "3", "--out", str(out), *SMALL_CLI]
    assert main(args) == CORRUPT
    err = capsys.readouterr().err
    assert (
        err.startswith(f"error: {ckpt}: corrupt checkpoint")
        and f"the previous checkpoint cannot serve either ({prev}: corrupt checkpoint" in err
        and err.count("\n") == 1
    ), err


def test_a_checkpoint_written_before_digests_resumes_and_is_checked_by_its_crc(tmp_path, monkeypatch, reference):
    out = crashed_run(tmp_path / "run", monkeypatch, 3)
    (out / "checkpoint.sha256").unlink(missing_ok=True)  # as a run in progress today has none
    with warnings.catch_warnings():
        warnings.simplefilter("error", RunWarning)
        resume(out)
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), pd.read_csv(reference / "eval.csv"))
    assert sha256(out / "checkpoint.pt") in (out / "checkpoint.sha256").read_text()  # it has a digest from now on
    out = crashed_run(tmp_path / "flipped", monkeypatch, 3)
    (out / "checkpoint.sha256").unlink()
    flip_bytes(out / "checkpoint.pt")
    with pytest.warns(
        RunWarning,
        match=rf"{out / 'checkpoint.pt'}: corrupt checkpoint, its member \S+ fails its "
        rf"CRC-32 \(bytes changed\); resuming from the previous checkpoint",
    ):
        resume(out)


def test_a_crash_while_a_checkpoint_is_replaced_leaves_each_file_verifiable(tmp_path, monkeypatch):
    def state(step):
        return {
            "agent": {"w": torch.full((2,), float(step))},
            "optimizers": {},
            "counters": {"step": step},
            "rng": {},
            "episodes": [],
        }

    run = RunDir(tmp_path)
    run.save_checkpoint(state(1))
    run.save_checkpoint(state(2))
    real = run_dir.atomic_write_bytes
    for crash_at, latest in (("checkpoint.pt", 2), ("checkpoint.sha256", 3)):
        writes = []

        def write(path, data, previous=None, writes=writes, crash_at=crash_at):
            writes.append(path.name)
            if path.name == crash_at and writes.count(crash_at) == (1 if crash_at == "checkpoint.pt" else 2):
                raise Crash  # before the rename of the checkpoint, or of the digest file after it
            real(path, data, previous)

        monkeypatch.setattr(run_dir, "atomic_write_bytes", write)
        with pytest.raises(Crash):
            run.save_checkpoint(state(3))
        monkeypatch.undo()
        with warnings.catch_warnings():
            warnings.simplefilter("error", RunWarning)
            assert RunDir(tmp_path).resume_checkpoint()["counters"]["step"] == latest
        assert RunDir(tmp_path).read_checkpoint(tmp_path / "checkpoint.prev.pt")[0]["counters"]["step"] == latest - 1


def test_a_non_finite_checkpoint_is_neither_written_nor_resumed_as_good(tmp_path, monkeypatch, reference):
    out = crashed_run(tmp_path / "run", monkeypatch, 3)
    ckpt, prev = out / "checkpoint.pt", out / "checkpoint.prev.pt"
    name = nan_checkpoint(ckpt)
    with pytest.warns(
        RunWarning,
        match=rf"{ckpt}: the agent's weights hold non-finite values \({re.escape(name)} "
        rf"\(1 of \d+ values\)\): not a good checkpoint; resuming from the previous "
        rf"checkpoint {prev}",
    ):
        resume(out)
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), pd.read_csv(reference / "eval.csv"))
    state = safe_load(ckpt)
    poison(state["agent"], float("inf"))
    with pytest.raises(
        NonFiniteError,
        match=rf"the agent's weights hold non-finite values .*not checkpointed, the "
        rf"last good checkpoint is {ckpt}",
    ):
        RunDir(out).save_checkpoint(state)


def test_evaluate_on_a_non_finite_checkpoint_is_one_line_exit_4(smoke_source, tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(smoke_source, run)
    name = nan_checkpoint(run / "checkpoint.pt")
    assert main(["evaluate", "--run", str(run), "--episodes", "1"]) == NON_FINITE
    err = capsys.readouterr().err
    assert re.fullmatch(
        rf"error: {run / 'checkpoint.pt'}: the agent's weights hold non-finite values "
        rf"\({re.escape(name)} \(1 of \d+ values\)\): not a good checkpoint\n",
        err,
    ), err


# ---------------------------------------------------------------- 5, 6, 8: one line, the documented exit code


def read_only(monkeypatch, folder):
    """Writes below folder fail as a read-only mount answers them (EROFS)."""
    real_open, real_mkdir = builtins.open, os.mkdir

    def refuse(path):
        if str(path).startswith(str(folder)):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))

    def open_(path, mode="r", *rest, **kwargs):
        if set(mode) & set("wax+"):
            refuse(path)
        return real_open(path, mode, *rest, **kwargs)

    def mkdir(path, *rest, **kwargs):
        if not os.path.exists(path):
            refuse(path)
        return real_mkdir(path, *rest, **kwargs)

    monkeypatch.setattr(builtins, "open", open_)
    monkeypatch.setattr(os, "mkdir", mkdir)


def test_a_read_only_out_is_one_line_of_bad_input(tmp_path, monkeypatch, capsys, smoke_source):
    ro = tmp_path / "ro"
    ro.mkdir()
    read_only(monkeypatch, ro)
    for args, folder in (
        (["train", "--params", "smoke", "--tasks", "hopper", "--out", str(ro / "run")], ro / "run"),
        (["transfer", "--source", str(smoke_source), "--target", "walker2d", "--out", str(ro)], ro),
        (["study", "--profile", "smoke", "--out", str(ro / "study")], ro / "study"),
    ):
        assert main([*args, *(SMALL_CLI if args[0] != "study" else [])]) == BAD_INPUT
        assert capsys.readouterr().err == (
            f"error: out: cannot write into {folder} (Read-only file system); nothing "
            f"was written, rerun once it is writable\n"
        )
    assert list(ro.iterdir()) == []


def test_report_on_a_read_only_root_names_root(tmp_path, monkeypatch, capsys):
    folder = baseline(tmp_path)
    read_only(monkeypatch, tmp_path)
    assert main(["report", "--profile", "smoke", "--root", str(tmp_path)]) == BAD_INPUT
    assert capsys.readouterr().err == (
        f"error: root: cannot write into {tmp_path} (Read-only file system); nothing "
        f"was written, rerun once it is writable\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == [folder.name]


def test_report_of_an_empty_folder_is_one_line_of_bad_input(tmp_path, capsys):
    assert main(["report", "--profile", "smoke", "--root", str(tmp_path)]) == BAD_INPUT
    assert capsys.readouterr().err == f"error: root: no complete run folders below {tmp_path}\n"


@pytest.mark.slow
def test_a_failed_report_prints_its_cause_with_its_exit_code(tmp_path, capsys):
    from conftest import write_sweep_run

    section = {
        **study.load_grid(study.GRID, "smoke"),
        "seeds": [0],
        "report": {"omega": 0.2, "final_window": -200, "n_boot": 100},
    }  # the notebook refuses it
    grid, root = tmp_path / "grid.yaml", tmp_path / "study"
    grid.write_text(yaml.safe_dump({"smoke": section}))
    runs_ = study.expand(grid, "smoke")
    for run in runs_[:-1]:
        write_sweep_run(root, run, {r.name: r for r in runs_}, {})
    assert main(["report", "--profile", "smoke", "--root", str(root), "--grid", str(grid)]) == BAD_INPUT
    assert capsys.readouterr().err == (
        f"error: window must be > 0 environment steps, got -200.0 (the report's log: {root / 'report.log'})\n"
    )


@pytest.mark.parametrize("n", [0, -1])
def test_max_parallel_below_one_is_refused(n, capsys):
    assert main(["study", "--profile", "smoke", "--dry-run", "--max-parallel", str(n)]) == BAD_INPUT
    assert capsys.readouterr().err == f"error: max_parallel: must be at least 1; got {n}\n"


def _cmdline(process) -> str:
    import psutil

    try:
        return " ".join(process.cmdline())
    except psutil.Error:  # ended meanwhile
        return ""


@pytest.mark.slow
def test_sigterm_stops_a_study_saying_what_is_done_and_how_to_resume(tmp_path):
    import psutil

    root = tmp_path / "study"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ftlkit", "study", "--profile", "smoke", "--out", str(root)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline, children = time.time() + 300, []
    while proc.poll() is None and time.time() < deadline:  # until the first run's papermill and kernel run
        children = psutil.Process(proc.pid).children(recursive=True)
        if any("ipykernel_launcher" in _cmdline(c) for c in children):
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGTERM
    assert (
        f"\nstudy: stopped by SIGTERM; 0 of 7 runs complete in {root}; the runs that were running resume from their "
        f"last checkpoint: rerun the same command to resume\n"
    ) in err, err
    gone, alive = psutil.wait_procs(children, timeout=30)
    assert children and not alive  # papermill and its kernel died with the study


def test_a_yaml_tag_that_would_run_code_is_refused(tmp_path, capsys):
    pwned = tmp_path / "pwned"
    profile = tmp_path / "mine.yaml"
    profile.write_text(f"steps: !!python/object/apply:os.system ['touch {pwned}']\n")
    assert main(["train", "--params", str(profile), "--out", str(tmp_path / "run")]) == BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith(f"error: params: {profile}") and err.count("\n") == 1, err
    assert not pwned.exists() and not (tmp_path / "run").exists()


def test_the_fault_table_names_tests_that_exist():
    """docs/reliability.md's table of faults probed names each test as tests/FILE::NAME; each exists."""
    doc = (study.REPO / "docs" / "reliability.md").read_text()
    named = re.findall(r"`(tests/[\w/]+\.py)::(\w+)`", doc)
    assert len(named) >= 30
    for path, name in named:
        assert re.search(rf"^def {name}\(", (study.REPO / path).read_text(), re.M), f"{path}::{name}"
