"""The pendulum plateau factorial (ftlkit.investigations.plateau): its runs, their read-out and the command."""

import csv

import pytest

from ftlkit.__main__ import main
from ftlkit.errors import ConfigError
from ftlkit.investigations import plateau
from ftlkit.investigations.jobs import train_command
from ftlkit.investigations.plateau import Stage

from conftest import write_final_eval


def test_the_collapse_stage_is_the_full_factorial_seed_by_seed():
    runs = plateau.planned_runs("collapse")
    assert len(runs) == 8 * 5 and len({name for name, _, _ in runs}) == 40
    assert [seed for _, _, seed in runs[:8]] == [0] * 8  # every cell of a seed before the next seed
    assert {tuple(cell.values()) for _, cell, _ in runs[:8]} == {
        (i, e, t) for i in ("keras", "torch") for e in (1e-7, 1e-4) for t in (50, 100)
    }
    assert runs[0][0] == "keras_eps1e-07_ts50_s0" and runs[0][1] == plateau.DEFAULT_CELL
    assert [dict(c) for c in plateau.STAGES["long"].cells] == [plateau.DEFAULT_CELL, plateau.FAITHFUL_CELL]


def test_a_run_is_the_cpu_profile_on_the_pendulum_with_the_cell_s_factors():
    cell = {"init": "torch", "adam_eps": 1e-4, "train_steps": 100}
    command = train_command(plateau.PROFILE, plateau.TASK, 3, {**cell, "steps": 6000})
    text = " ".join(command)
    assert "train --params cpu --tasks invertedpendulum --seed 3 --no-progress" in text and command[-1] == "--out"
    for item in ("init=torch", "adam_eps=0.0001", "train_steps=100", "steps=6000", "threads=1"):
        assert f"--set {item}" in text


def test_bad_stage_and_workers_are_refused_before_any_run(tmp_path):
    with pytest.raises(ConfigError, match="stage: unknown stage 'x'; allowed: collapse, long"):
        plateau.run_stage("x", out=tmp_path / "o", results=tmp_path / "r")
    with pytest.raises(ConfigError, match="workers: must be a positive integer; got 0"):
        plateau.run_stage("collapse", 0, tmp_path / "o", tmp_path / "r")
    assert not (tmp_path / "o").exists()


def write_run(folder, actions, returns):
    """A published run: train.csv's rounds at 2000 to 5000 steps with the episodes' mean actions,
    eval.csv's returns at 0, 5000 and 6000 steps."""
    folder.mkdir(parents=True)
    (folder / "done").write_text("")
    with open(folder / "train.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "step",
                "updates",
                "actor_grad_norm",
                "policy_mean_abs",
                "policy_std",
                "policy_saturated",
                "episode_action",
            ]
        )
        for k, action in enumerate(actions):
            w.writerow([2000 + 1000 * k, 50 * (k + 1), 0.001, 4.9, 0.1, 0.99, action])
    with open(folder / "eval.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "task", "episode", "return", "length"])
        for step, ret in zip((0, 5000, 6000), returns):
            w.writerow([step, "invertedpendulum", 0, ret, 1000])


def test_the_summary_counts_the_seeds_that_push_against_one_end_and_those_that_learned(tmp_path):
    # the learning check's random policy -900 on the pendulum: learned from -900 + 0.25 * (883 + 900) = -454.25
    check = tmp_path / "evidence"
    write_final_eval(check / "invertedpendulum_s0", "invertedpendulum", [-835], [-890, -910])
    cell = plateau.cell_name(plateau.DEFAULT_CELL)
    write_run(tmp_path / "collapse" / f"{cell}_s0", [0.1, 0.88, 0.87, -0.88], (-900, -835, -836))  # wall to wall
    write_run(tmp_path / "collapse" / f"{cell}_s1", [0.9, 0.88, 0.2, 0.1], (-900, -400, -200))  # left the wall
    write_run(tmp_path / "collapse" / f"{cell}_s2", [0.0, 0.5, 0.6, 0.5], (-900, -400, -600))  # never pinned
    runs, cells = plateau.summary("collapse", tmp_path, check)
    assert list(runs.collapsed) == [True, False, False]
    assert list(runs.learned) == [False, True, False] and list(runs.learned_at.fillna(-1)) == [-1, 5000, 5000]
    assert runs.threshold.iloc[0] == pytest.approx(-454.25)
    row = cells.loc[cell]
    assert (row.seeds, row.collapsed, row.learned) == (3, 1, 1)
    assert row.return_5000 == pytest.approx((-835 - 400 - 400) / 3)
    assert row.return_final == pytest.approx((-836 - 200 - 600) / 3) and row.best == -200
    assert (
        main(["plateau", "summary", "--stage", "collapse", "--results", str(tmp_path), "--learning-check", str(check)])
        == 0
    )
    assert {"runs.csv", "cells.csv", "curves.png"} <= {p.name for p in (tmp_path / "collapse").iterdir()}


def test_the_summary_of_no_run_is_one_line_naming_the_folder(tmp_path, capsys):
    write_final_eval(tmp_path / "evidence" / "invertedpendulum_s0", "invertedpendulum", [-835], [-900])
    assert (
        main(
            [
                "plateau",
                "summary",
                "--stage",
                "collapse",
                "--results",
                str(tmp_path),
                "--learning-check",
                str(tmp_path / "evidence"),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"no complete run of stage 'collapse' in {tmp_path / 'collapse'}" in err


@pytest.mark.slow
def test_a_stage_trains_publishes_and_skips_what_is_published(tmp_path, monkeypatch):
    monkeypatch.setattr(plateau, "PROFILE", "smoke")
    monkeypatch.setitem(
        plateau.STAGES, "collapse", Stage(200, (0,), ((("init", "torch"), ("adam_eps", 1e-4), ("train_steps", 2)),))
    )
    published = []
    status = plateau.run_stage("collapse", 1, tmp_path / "out", tmp_path / "results", published.append)
    name = "torch_eps1e-04_ts2_s0"
    assert status == {name: "done"} and published == [tmp_path / "results" / "collapse" / name]
    dest = published[0]
    assert (dest / "done").exists() and not (dest / "episodes").exists() and not (dest / "checkpoint.pt").exists()
    header = (dest / "train.csv").read_text().splitlines()[0].split(",")
    assert {"policy_mean_abs", "policy_std", "policy_saturated", "episode_return", "episode_action"} <= set(header)
    assert "init: torch" in (dest / "params.yaml").read_text()
    assert plateau.run_stage("collapse", 1, tmp_path / "out", tmp_path / "results") == {name: "skipped"}
