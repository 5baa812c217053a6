"""Runs refused before any compute, each in one line: a baseline as a transfer's source unless asked, a run or a
local sweep that cannot fit in memory (and the replay estimate behind it); a run written before source_kind resumes."""

import pytest

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.training import memory
from ftlkit.training.experiment import train_run
from ftlkit.training.replay import load_episode
from ftlkit.training.run_dir import RunDir
from ftlkit.training.run_files import read_params, resolved_params

from conftest import FAST
from test_reliability import SMALL, SMALL_CLI  # noqa: F401


def test_a_baseline_is_refused_as_a_source_unless_asked(tmp_path, capsys):
    base = train_run(
        tmp_path / "base", "smoke", ["hopper"], seed=0, overrides={**FAST, "steps": 200}, progress=False
    ).path
    target = tmp_path / "target"
    args = [
        "transfer",
        "--source",
        str(base),
        "--target",
        "walker2d",
        "--params",
        "smoke",
        "--out",
        str(target),
        "--no-progress",
        "--set",
        "parallel=false",
        "--set",
        "threads=1",
        "--set",
        "steps=200",
    ]
    assert main(args) == 2
    assert capsys.readouterr().err == (
        f"error: source: {base} is a baseline run of the single task hopper, not a "
        f"multi-task source run; to transfer from it on purpose (single-source "
        f"transfer), pass --allow-single-source "
        f"(transfer_run(..., allow_single_source=True))\n"
    )
    assert not target.exists()
    assert main([*args, "--allow-single-source"]) == 0
    params = read_params(target)
    assert params["source_kind"] == "baseline" and params["source_tasks"] == ["hopper"]


def test_a_run_written_before_source_kind_still_resumes(tmp_path, smoke_source):
    cfg = RunDir(smoke_source).config()
    run = RunDir(tmp_path / "old")
    old = resolved_params(cfg)
    del old["source_kind"]  # a params.yaml written before the key existed
    run.start(old)
    run.check_compatible(resolved_params(cfg, source_kind="source"))
    run.start(resolved_params(cfg, source_kind="source"))
    with pytest.raises(ValueError, match="source_kind: run has 'source', asked 'baseline'"):
        run.check_compatible(resolved_params(cfg, source_kind="baseline"))


def test_a_run_that_cannot_fit_in_memory_is_refused_before_compute(tmp_path, monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 2**20)
    with pytest.raises(
        ValueError,
        match=r"steps: a run of 400 environment steps needs about [\d.]+ MiB of memory "
        r"\(replay [\d.]+ MiB for 204 frames, model state [\d.]+ MiB\), more than "
        r"the 1.0 MiB available on this machine",
    ):
        train_run(tmp_path / "run", "smoke", ["hopper"], seed=3, overrides=SMALL, progress=False)
    assert not (tmp_path / "run").exists()


def test_the_replay_estimate_is_the_replay_of_a_real_run(tmp_path):
    """Halfcheetah's episodes never end early: the replay holds exactly the estimated bytes."""
    run = train_run(tmp_path / "run", "smoke", ["halfcheetah"], seed=3, overrides=SMALL, progress=False)
    held = sum(
        ep.obs.nbytes + ep.action.nbytes + ep.reward.nbytes
        for ep in (load_episode(p) for p in run.episodes_dir.iterdir())
    )
    assert held == memory.replay_bytes(run.config())


def test_a_local_sweep_refuses_a_max_parallel_that_cannot_fit(tmp_path, monkeypatch):
    runs = study.expand(
        {
            "smoke": {
                "targets": {"walker2d": [["halfcheetah", "hopper"]]},
                "omegas": [0.2],
                "seeds": [0, 1],
                "source_seed": 0,
                "source_steps": 400,
                "target_steps": 400,
                "baseline": True,
            }
        },
        "smoke",
    )
    needs = sorted((study.run_memory(r) for r in runs), reverse=True)
    monkeypatch.setattr(memory, "available_bytes", lambda: needs[0] + needs[1] - 1)
    with pytest.raises(
        ValueError,
        match=r"max_parallel: 2 runs at a time need up to [\d.]+ MiB of memory "
        r"\(transfer_.*\), more than the [\d.]+ MiB available on this machine; use "
        r"--max-parallel 1 or less",
    ):
        study.run_study(runs, tmp_path / "study", max_parallel=2)
    assert not (tmp_path / "study").exists()
    assert "with 2 run(s) at a time: up to" in study.describe(runs, max_parallel=2)
    assert study.ray_options({"num_cpus": 1, "num_gpus": 0}, {}, needs[0]) == {
        "num_cpus": 1,
        "num_gpus": 0,
        "memory": needs[0],
    }


def test_a_yaml_syntax_error_names_the_file_and_line(tmp_path, capsys):
    profile = tmp_path / "mine.yaml"
    profile.write_text("steps: 100\nbatch_size: 4\ntasks: [hopper\n")
    out = tmp_path / "run"
    assert main(["train", "--params", str(profile), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: params: {profile}, line 4: not valid YAML") and err.count("\n") == 1, err
    assert not out.exists()
