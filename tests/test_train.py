import csv

import pandas as pd
import pytest
import torch
import yaml

import ftlkit.training.train as train_mod
from ftlkit.training.experiment import train_run
from ftlkit.training.run_dir import RunDir

from conftest import FAST

STEPS = {**FAST, "steps": 500}


def read_eval(path):
    return pd.read_csv(path / "eval.csv")


def test_smoke_run_writes_the_run_folder(smoke_source):
    run = RunDir(smoke_source)
    params = yaml.safe_load(run.params_file.read_text())
    assert params["tasks"] == ["hopper", "invertedpendulum"] and params["kind"] == "source"
    ev = read_eval(smoke_source)
    assert list(ev.columns) == ["step", "task", "episode", "return", "length"]
    assert set(ev.task) == {"hopper", "invertedpendulum"} and ev.step.is_monotonic_increasing
    assert ev.step.max() >= 400
    tr = pd.read_csv(run.train_file)
    assert {"step", "model_loss", "kl", "actor_loss", "value_loss", "model_grad_norm", "update_s", "wall_s"} <= set(
        tr.columns
    )
    assert tr.wall_s.is_monotonic_increasing and (tr.wall_s > 0).all()
    ckpt = torch.load(run.checkpoint_file, weights_only=True)
    assert {"agent", "optimizers", "counters", "rng", "episodes"} <= set(ckpt)
    assert "rssm.action_in.weight" in ckpt["agent"]
    assert ckpt["counters"]["step"] >= 400
    files = sorted(p.name for p in run.episodes_dir.iterdir())
    assert files == sorted(ckpt["episodes"]) and all(f.endswith(".npz") for f in files)
    assert run.complete


def test_same_seed_same_run_and_resume_continues(tmp_path, monkeypatch):
    full = tmp_path / "full"
    train_run(full, "smoke", ["hopper"], seed=3, overrides=STEPS, progress=False)

    # Interrupt a second run of the same config after its first evaluation, then rerun it.
    part = tmp_path / "part"
    real_evaluate = train_mod.evaluate
    calls = {"n": 0}

    def interrupted(*args, **kwargs):
        out = real_evaluate(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] == 2:  # killed after the second eval's rows were written, before its checkpoint
            raise KeyboardInterrupt
        return out

    monkeypatch.setattr(train_mod, "evaluate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train_run(part, "smoke", ["hopper"], seed=3, overrides=STEPS, progress=False)
    monkeypatch.setattr(train_mod, "evaluate", real_evaluate)
    first_episode = sorted((part / "episodes").iterdir())[0]
    mtime = first_episode.stat().st_mtime_ns
    train_run(part, "smoke", ["hopper"], seed=3, overrides=STEPS, progress=False)

    assert first_episode.stat().st_mtime_ns == mtime  # prefill did not run again
    pd.testing.assert_frame_equal(read_eval(part), read_eval(full))  # same curve as never interrupted
    assert not read_eval(part).duplicated(["step", "task", "episode"]).any()
    assert pd.read_csv(part / "train.csv").step.is_unique


def test_complete_run_does_nothing_and_other_config_is_refused(smoke_source, capsys):
    before = (smoke_source / "eval.csv").read_bytes()
    train_run(
        smoke_source, "smoke", ["hopper", "invertedpendulum"], seed=0, overrides={**FAST, "steps": 400}, progress=False
    )
    assert "nothing to do" in capsys.readouterr().out
    with pytest.raises(ValueError, match="batch_size"):
        train_run(
            smoke_source,
            "smoke",
            ["hopper", "invertedpendulum"],
            seed=0,
            overrides={**FAST, "steps": 400, "batch_size": 7},
            progress=False,
        )
    assert (smoke_source / "eval.csv").read_bytes() == before


def test_multitask_prefill_one_episode_per_task_and_padding(smoke_source):
    ckpt = torch.load(smoke_source / "checkpoint.pt", weights_only=True)
    first_two = sorted(ckpt["episodes"])[:2]
    assert ["hopper" in first_two[0], "invertedpendulum" in first_two[1]] == [True, True]
    assert ckpt["agent"]["rssm.action_in.weight"].shape[1] == 3  # padded to hopper's 3 dims


def test_a_multitask_round_gathers_train_every_steps_of_short_episodes(tmp_path):
    """hopper and walker2d end after 10 to 30 random steps: a round collects one episode of each
    task until train_every steps are in, so the updates per step stay train_steps per train_every."""
    out = tmp_path / "src"
    train_run(out, "smoke", ["hopper", "walker2d"], seed=0, overrides={**FAST, "steps": 400}, progress=False)
    rows = pd.read_csv(out / "train.csv")
    collected = rows["step"].diff().dropna()
    assert (collected >= 100).all() and collected.max() < 100 + 2 * 100  # train_every; at most one pass over
    assert (rows["updates"].diff().dropna() == 2).all()  # train_steps per round
    names = sorted(p.name for p in (out / "episodes").iterdir())
    tasks = [name.split("-")[1] for name in names]
    assert tasks.count("hopper") == tasks.count("walker2d") > 2 * len(rows)  # balanced, several per round


def test_round_updates_ratio_repays_a_rounds_overshoot_in_the_next(tmp_path):
    """round_updates 'ratio': after every round the run has done train_steps updates per train_every
    steps collected since the prefill, the coming round's train_every included (the authors' schedule),
    where 'fixed' (above) does train_steps a round whatever the round's overshoot."""
    out = tmp_path / "src"
    train_run(
        out,
        "smoke",
        ["hopper", "walker2d"],
        seed=0,
        overrides={**FAST, "steps": 400, "train_every": 40, "round_updates": "ratio"},
        progress=False,
    )
    rows = pd.read_csv(out / "train.csv")
    since_prefill = rows["step"] - rows["step"].iloc[0]
    assert (rows["updates"] == 2 * (since_prefill + 40) // 40).all()
    assert rows["updates"].diff().max() > 2  # an overshoot was repaid
    assert yaml.safe_load((out / "params.yaml").read_text())["round_updates"] == "ratio"


def test_round_updates_agree_where_rounds_collect_exactly_train_every_steps():
    from ftlkit.config import make_config

    fixed, ratio = (make_config("smoke", {"round_updates": rule, "envs_per_task": 2}) for rule in ("fixed", "ratio"))
    for n in range(5):  # n rounds done, each of exactly envs_per_task x train_every steps
        counters = train_mod.Counters(step=300 + n * 200, updates=n * 4, prefill_end=300)
        assert train_mod.updates_per_round(ratio, counters) == train_mod.updates_per_round(fixed, counters) == 4
    assert train_mod.updates_per_round(ratio, train_mod.Counters(step=300 + 250, updates=4, prefill_end=300)) == 5


@pytest.mark.slow
def test_cli_train_parallel(tmp_path):
    import subprocess
    import sys

    out = tmp_path / "cli"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ftlkit",
            "train",
            "--params",
            "smoke",
            "--tasks",
            "hopper,ant",
            "--seed",
            "1",
            "--out",
            str(out),
            "--set",
            "steps=200",
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(open(out / "eval.csv")))
    assert {r["task"] for r in rows} == {"hopper", "ant"}
    bad = subprocess.run(
        [sys.executable, "-m", "ftlkit", "train", "--tasks", "hoppr", "--out", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "tasks" in bad.stderr and not (tmp_path / "x").exists()


def test_evaluate_compares_with_random_policy(smoke_source):
    from ftlkit.training.experiment import evaluate_run

    rows = evaluate_run(smoke_source, episodes=2)
    assert {(r["task"], r["policy"]) for r in rows} == {
        (t, p) for t in ("hopper", "invertedpendulum") for p in ("dreamer", "random")
    }
    assert len(rows) == 8
    with pytest.raises(ValueError, match="episodes"):
        evaluate_run(smoke_source, episodes=0)


def test_cli_evaluate_tables_and_plots_runs(smoke_source, tmp_path, capsys):
    from ftlkit.__main__ import main

    plot = tmp_path / "evaluation.png"
    assert main(["evaluate", "--run", str(smoke_source), "--episodes", "1", "--plot", str(plot)]) == 0
    out = capsys.readouterr().out
    assert "random" in out and "dreamer" in out and f"plot: {plot}" in out
    assert plot.read_bytes().startswith(b"\x89PNG")
    assert main(["evaluate", "--run", str(smoke_source), "--plot", str(tmp_path / "x.jpg")]) == 2
    assert "plot:" in capsys.readouterr().err and not (tmp_path / "x.jpg").exists()
    assert main(["evaluate", "--run", str(smoke_source), "--run", str(tmp_path / "missing")]) == 2
    captured = capsys.readouterr()
    assert "missing has no checkpoint.pt" in captured.err and "dreamer" not in captured.out


def test_the_seed_streams_are_fixed_and_independent():
    """Every published run's resets and noise derive from these stream numbers: renumbering one
    changes every run. Different streams (and indices) give different seeds."""
    from ftlkit.training.factory import Stream, seed_for

    assert {s.name: int(s) for s in Stream} == {
        "COLLECT_RESET": 0,
        "EVAL_RESET": 1,
        "EXPLORE": 2,
        "REPLAY": 3,
        "FINAL_EVAL": 4,
    }
    seeds = {seed_for(0, stream, 7, i) for stream in Stream for i in range(3)}
    assert len(seeds) == 3 * len(Stream)
    assert seed_for(3, Stream.EXPLORE, 5) == seed_for(3, Stream.EXPLORE, 5)
