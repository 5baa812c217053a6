"""Crash safety, numerical faults, safe loading and bad input (each refused before compute)."""

import errno
import hashlib
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.errors import (
    EXIT_CODES,
    NON_FINITE_EXIT_CODE,
    CorruptFileError,
    DiskFullError,
    NonFiniteError,
    RunLockedError,
    RunWarning,
)
from ftlkit.model import losses
from ftlkit.training.experiment import train_run, transfer_run
from ftlkit.training.replay import load_episode
from ftlkit.training.run_dir import RunDir, exclusive_lock, safe_load

from conftest import FAST

CMD = [
    sys.executable,
    "-m",
    "ftlkit",
    "train",
    "--params",
    "smoke",
    "--tasks",
    "hopper,invertedpendulum",
    "--seed",
    "5",
    "--no-progress",
    "--set",
    "parallel=false",
    "--set",
    "threads=1",
    "--set",
    "steps=1500",
]


def folder_state(path, leave_out=()):
    """Every file below path (but those named in leave_out) and its bytes."""
    return {
        p.relative_to(path): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file() and p.name not in leave_out
    }


@pytest.mark.slow
def test_sigkill_at_a_random_point_then_resume(tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    subprocess.run([*CMD, "--out", str(full)], check=True, timeout=600)

    rng = random.Random(2024)  # the kill points are seeded
    ckpt = killed / "checkpoint.pt"
    for _ in range(2):
        before = ckpt.stat().st_mtime_ns if ckpt.exists() else None
        proc = subprocess.Popen([*CMD, "--out", str(killed)])
        deadline = time.time() + 300
        # Wait for a checkpoint written by this process, then kill it at a random moment.
        while (
            (not ckpt.exists() or ckpt.stat().st_mtime_ns == before) and proc.poll() is None and time.time() < deadline
        ):
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 1.0))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        assert proc.returncode == -signal.SIGKILL and not (killed / "done").exists()  # killed mid-run
    subprocess.run([*CMD, "--out", str(killed)], check=True, timeout=600)

    ev_full, ev_killed = pd.read_csv(full / "eval.csv"), pd.read_csv(killed / "eval.csv")
    assert not ev_killed.duplicated(["step", "task", "episode"]).any()
    # Deterministic on CPU: the resumed run's curve equals the one never killed.
    pd.testing.assert_frame_equal(ev_killed, ev_full)
    ckpt = torch.load(killed / "checkpoint.pt", weights_only=True)
    names = sorted(p.name for p in (killed / "episodes").iterdir())
    assert names == sorted(ckpt["episodes"])
    for name in names:  # no truncated episode file
        load_episode(killed / "episodes" / name)
    assert pd.read_csv(killed / "train.csv").updates.is_unique


def test_non_finite_loss_stops_with_name_and_step_keeping_checkpoint(tmp_path, monkeypatch):
    out = tmp_path / "nan"
    real = losses.reward_log_likelihood
    calls = {"n": 0}

    def poisoned(*args):
        calls["n"] += 1
        value = real(*args)
        return value * float("nan") if calls["n"] > 4 else value

    monkeypatch.setattr(losses, "reward_log_likelihood", poisoned)
    with pytest.raises(NonFiniteError, match=r"reward_ll is nan at update 5 \(environment step \d+\)"):
        train_run(out, "smoke", ["hopper"], seed=0, overrides={**FAST, "steps": 400, "eval_every": 100}, progress=False)
    ckpt = safe_load(out / "checkpoint.pt")
    assert ckpt["counters"]["updates"] == 4
    assert all(torch.isfinite(v).all() for v in ckpt["agent"].values())


class Exploit:
    """Unpickling it would create the file `marker`."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_code_in_checkpoint_is_refused(tmp_path, smoke_source):
    bad = tmp_path / "bad.pt"
    pwned = tmp_path / "pwned"
    torch.save({"agent": Exploit(pwned)}, bad)
    with pytest.raises(ValueError, match="refused to load"):
        safe_load(bad)
    # A source run whose checkpoint would run code is refused before training.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("params.yaml", "done"):
        (src / name).write_bytes((smoke_source / name).read_bytes())
    torch.save({"agent": Exploit(pwned)}, src / "checkpoint.pt")
    with pytest.raises(ValueError, match="refused to load"):
        transfer_run(tmp_path / "t", src, "walker2d", profile="smoke", overrides=FAST, progress=False)
    assert not (tmp_path / "t").exists() and not pwned.exists()


def test_unknown_key_in_yaml_profile(tmp_path):
    profile = tmp_path / "mine.yaml"
    profile.write_text("steps: 100\nbatchsize: 3\n")
    with pytest.raises(ValueError, match="unknown config key 'batchsize'"):
        train_run(tmp_path / "r", profile, ["hopper"], progress=False)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["train", "--tasks", "hopper,pong"], "tasks: unknown task 'pong'"),
        (["train", "--tasks", ","], "tasks: ',' is not valid YAML; expected a list"),
        (["train", "--tasks", "hopper", "--set", "steps=0"], "steps: must be a positive integer"),
        (["train", "--tasks", "hopper", "--set", "steps=-10"], "steps: must be a positive integer"),
        (["train", "--tasks", "hopper", "--set", "batchsize=3"], "unknown config key 'batchsize'"),
        (["train", "--tasks", "hopper", "--set", "image_size=48"], "image_size: 48 is not allowed; allowed: 64"),
        (["transfer", "--target", "walker2d", "--omega", "2"], "omega: must be a number in [0, 1]"),
        (["transfer", "--target", "walker2d", "--set", "omega=abc"], "omega: expected None or a number"),
        (["transfer", "--target", "chess"], "tasks: unknown task 'chess'"),
        (["transfer", "--target", "walker2d", "--plan", "half"], "argument --plan: invalid choice: 'half'"),
    ],
)
def test_bad_cli_input_is_refused_before_compute(smoke_source, args, needle):
    before = folder_state(smoke_source)
    extra = ["--source", str(smoke_source)] if args[0] == "transfer" else []
    proc = subprocess.run(
        [sys.executable, "-m", "ftlkit", *args, *extra, "--out", str(smoke_source)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and needle in proc.stderr, proc.stderr
    assert folder_state(smoke_source) == before  # the existing run folder is untouched


def checkpoint_state(step: int) -> dict:
    """A small state with every key of a run's checkpoint (ftlkit.training.run_dir.CHECKPOINT_KEYS), its weight
    `step`."""
    return {
        "agent": {"w": torch.full((2,), float(step))},
        "optimizers": {},
        "counters": {"step": step},
        "rng": {},
        "episodes": [],
    }


def test_checkpoint_write_is_atomic(tmp_path):
    run = RunDir(tmp_path)
    for step in (1, 2):
        run.save_checkpoint(checkpoint_state(step))
    assert not list(tmp_path.glob("*.tmp"))
    np.testing.assert_array_equal(run.load_checkpoint()["agent"]["w"].numpy(), [2.0, 2.0])
    np.testing.assert_array_equal(safe_load(run.previous_checkpoint_file)["agent"]["w"].numpy(), [1.0, 1.0])


# ---------------------------------------------------------------- faults injected (issue 14)

SMALL = {**FAST, "steps": 400, "eval_every": 100}  # four checkpoints: after the prefill and at 200, 300, 400
SMALL_CLI = ["--no-progress", *[f"--set={k}={str(v).lower()}" for k, v in SMALL.items()]]


class Crash(Exception):
    """A crash injected after a checkpoint (as a SIGKILL would leave the folder)."""


def crash_after_checkpoint(monkeypatch, n):
    real = RunDir.save_checkpoint
    saved = {"n": 0}

    def save(self, state):
        real(self, state)
        saved["n"] += 1
        if saved["n"] == n:
            raise Crash

    monkeypatch.setattr(RunDir, "save_checkpoint", save)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A small hopper run never interrupted: what every resumed run must reproduce."""
    out = tmp_path_factory.mktemp("reference") / "run"
    train_run(out, "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)
    return out


def crashed_run(out, monkeypatch, n):
    """The small hopper run stopped right after its n-th checkpoint; its folder."""
    crash_after_checkpoint(monkeypatch, n)
    with pytest.raises(Crash):
        train_run(out, "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)
    monkeypatch.undo()
    return out


def cut_in_half(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def logged_step(out):
    return max(pd.read_csv(out / "train.csv")["step"].max(), pd.read_csv(out / "eval.csv")["step"].max())


def test_a_truncated_checkpoint_resumes_from_the_previous_one(tmp_path, monkeypatch, reference):
    out = tmp_path / "run"
    crashed_run(out, monkeypatch, 3)
    step = safe_load(out / "checkpoint.prev.pt")["counters"]["step"]
    lost = logged_step(out) - step
    cut_in_half(out / "checkpoint.pt")
    with pytest.warns(
        RunWarning,
        match=rf"{out / 'checkpoint.pt'}: corrupt checkpoint.*resuming from the previous "
        rf"checkpoint .*at environment step {step:,};.*: {lost:,} environment steps "
        rf"are lost and computed again",
    ):
        train_run(out, "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)
    assert lost > 0 and (out / "done").exists()
    # Nothing else is lost: the curve equals the run never interrupted.
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), pd.read_csv(reference / "eval.csv"))
    assert pd.read_csv(out / "train.csv")["updates"].is_unique


def test_a_corrupt_checkpoint_without_fallback_is_one_line_naming_the_file(tmp_path, smoke_source, capsys):
    ckpt = tmp_path / "source" / "checkpoint.pt"
    shutil.copytree(smoke_source, ckpt.parent)
    (ckpt.parent / "checkpoint.prev.pt").unlink()
    cut_in_half(ckpt)
    # in evaluate: its digest differs (a run of older code, without one: not a whole torch archive)
    assert main(["evaluate", "--run", str(ckpt.parent), "--episodes", "1"]) == EXIT_CODES[CorruptFileError]
    assert capsys.readouterr().err == (
        f"error: {ckpt}: corrupt checkpoint, its sha256 "
        f"{hashlib.sha256(ckpt.read_bytes()).hexdigest()} is not the one written with "
        f"it ({ckpt.parent / 'checkpoint.sha256'}): its bytes changed, or another file "
        f"took its place\n"
    )
    (ckpt.parent / "checkpoint.sha256").unlink()
    assert main(["evaluate", "--run", str(ckpt.parent), "--episodes", "1"]) == EXIT_CODES[CorruptFileError]
    assert capsys.readouterr().err == f"error: {ckpt}: corrupt checkpoint, not a whole torch archive (truncated?)\n"
    # as a transfer's source: refused before the target folder exists
    target = tmp_path / "target"
    assert (
        main(
            [
                "transfer",
                "--source",
                str(ckpt.parent),
                "--target",
                "walker2d",
                "--params",
                "smoke",
                "--out",
                str(target),
                *SMALL_CLI,
            ]
        )
        == EXIT_CODES[CorruptFileError]
    )
    assert f"error: {ckpt}: corrupt checkpoint" in capsys.readouterr().err and not target.exists()
    # on resume, with no previous checkpoint to fall back to
    (ckpt.parent / "done").unlink()
    with pytest.raises(CorruptFileError, match=rf"{ckpt}: corrupt checkpoint.*no previous checkpoint to resume"):
        train_run(
            ckpt.parent,
            "smoke",
            ["hopper", "invertedpendulum"],
            seed=0,
            overrides={**FAST, "steps": 400},
            progress=False,
        )


def test_a_truncated_episode_file_is_left_out_with_a_warning(tmp_path, monkeypatch):
    out = tmp_path / "run"
    crashed_run(out, monkeypatch, 2)
    listed = safe_load(out / "checkpoint.pt")["episodes"]
    victim = listed[1]
    cut_in_half(out / "episodes" / victim)
    steps = victim.removesuffix(".npz").rsplit("-", 1)[-1]
    with pytest.warns(
        RunWarning,
        match=rf"{out / 'episodes' / victim}: the episode cannot be read \(BadZipFile.*"
        rf"its {steps} agent steps of replay data are lost, 1 of the {len(listed)} "
        rf"episodes",
    ):
        train_run(out, "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)
    final = safe_load(out / "checkpoint.pt")["episodes"]
    assert (out / "done").exists() and victim not in final and set(listed) - {victim} <= set(final)
    assert len({name.split("-")[0] for name in final}) == len(final)  # no index given twice
    assert sorted(p.name for p in (out / "episodes").iterdir()) == sorted(final)
    for name in final:
        load_episode(out / "episodes" / name)


def test_a_full_disk_names_the_file_and_the_intact_checkpoint(tmp_path, monkeypatch, capsys, reference):
    out, real_fsync, writes = tmp_path / "run", os.fsync, {"n": 0}

    def fsync(fd):  # the third checkpoint finds the device full
        if "checkpoint.pt" in os.readlink(f"/proc/self/fd/{fd}"):
            writes["n"] += 1
            if writes["n"] == 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    args = ["train", "--params", "smoke", "--tasks", "hopper", "--seed", "3", "--out", str(out), *SMALL_CLI]
    assert main(args) == EXIT_CODES[DiskFullError]
    monkeypatch.undo()
    step = safe_load(out / "checkpoint.pt")["counters"]["step"]
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"error: could not write {out / 'checkpoint.pt'}: no space left on the device; the previous "
        f"checkpoint, at environment step {step:,}, is intact ({out / 'checkpoint.pt'}): free space and "
        f"rerun to resume from it (traceback in {out / 'log.txt'})"
    ]
    assert "Traceback" in (out / "log.txt").read_text()
    assert not list(out.rglob("*.tmp"))  # no partial file left behind
    assert main(args) == 0  # space again: it resumes, and nothing was lost
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), pd.read_csv(reference / "eval.csv"))


def test_a_partial_csv_row_is_removed_when_the_disk_is_full(tmp_path, monkeypatch):
    run = RunDir(tmp_path)
    run.append_rows(run.eval_file, [{"step": 1, "x": 2}])
    before = run.eval_file.read_bytes()
    monkeypatch.setattr(os, "fsync", lambda fd: (_ for _ in ()).throw(OSError(errno.ENOSPC, "full")))
    with pytest.raises(DiskFullError, match=f"could not write {run.eval_file}: no space left"):
        run.append_rows(run.eval_file, [{"step": 100, "x": 3}])
    assert run.eval_file.read_bytes() == before


HOLD_LOCK = """
import sys, time
from ftlkit.training.run_dir import RunDir
with RunDir(sys.argv[1]).writer():
    print("locked", flush=True)
    time.sleep(600)
"""


@pytest.mark.slow
def test_a_second_writer_is_refused_naming_the_holder(tmp_path, capsys):
    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        args = ["train", "--params", "smoke", "--tasks", "hopper", "--seed", "3", "--out", str(out), *SMALL_CLI]
        assert main(args) == EXIT_CODES[RunLockedError]
        err = capsys.readouterr().err
        assert (
            err.startswith(
                f"error: out: the run folder {out} is in use by another process (PID {holder.pid} on "
                f"host {socket.gethostname()}, since "
            )
            and err.count("\n") == 1
        ), err
        assert sorted(p.name for p in out.iterdir()) == ["lock"]  # the second writer wrote nothing
    finally:
        holder.kill()
        holder.wait()
    # The kernel released the lock of the killed holder: no stale lock, the run starts.
    assert main(args) == 0 and (out / "done").exists() and (out / "lock").read_text() == ""


def test_a_run_executed_elsewhere_is_not_executed_twice(tmp_path):
    runs = study.expand(
        {
            "smoke": {
                "targets": {"walker2d": [["halfcheetah", "hopper"]]},
                "omegas": [0.2],
                "seeds": [0],
                "source_seed": 0,
                "source_steps": 400,
                "target_steps": 400,
                "baseline": True,
            }
        },
        "smoke",
    )
    run = runs[0]
    with exclusive_lock(tmp_path / f"{run.executed}.lock", "test"):
        assert not study.execute_run(run, tmp_path, retries=0)
    assert not (tmp_path / run.log).exists() and not (tmp_path / run.executed).exists()


def test_a_non_finite_loss_is_one_line_with_its_exit_code(tmp_path, monkeypatch, capsys):
    out = tmp_path / "nan"
    real = losses.reward_log_likelihood
    monkeypatch.setattr(losses, "reward_log_likelihood", lambda *args: real(*args) * float("nan"))
    args = ["train", "--params", "smoke", "--tasks", "hopper", "--out", str(out), *SMALL_CLI]
    assert main(args) == NON_FINITE_EXIT_CODE
    err = capsys.readouterr().err
    assert re.fullmatch(
        rf"error: reward_ll is nan at update 1 \(environment step \d+\); the last good checkpoint "
        rf"is {out / 'checkpoint.pt'} \(traceback in {out / 'log.txt'}\)\n",
        err,
    ), err
    assert "NonFiniteError" in (out / "log.txt").read_text()
