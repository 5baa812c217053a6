"""The learning check (ftlkit.evidence): its verdict against a random policy and the paper's baseline."""
import csv

import pytest

from ftlkit import evidence
from ftlkit.runset import run_jobs


def write_published(folder, task, dreamer, random):
    folder.mkdir(parents=True)
    with open(folder / "final.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "policy", "episode", "return"])
        for policy, returns in (("dreamer", dreamer), ("random", random)):
            w.writerows([task, policy, k, r] for k, r in enumerate(returns))
    (folder / "sessions.csv").write_text("code,cpu,precision\nabc1234,AMD EPYC,float32\n")


def test_a_run_learned_when_it_closes_a_quarter_of_the_gap_from_random_to_the_paper(tmp_path):
    # pendulum: random -900, the paper's final baseline 883: the threshold is -900 + 0.25 * 1783 = -454.25
    write_published(tmp_path / "invertedpendulum_s0", "invertedpendulum", [-835, -837], [-890, -910])
    write_published(tmp_path / "invertedpendulum_s1", "invertedpendulum", [-450, -440], [-890, -910])
    table = evidence.verdict(tmp_path).set_index("run")
    assert table.loc["invertedpendulum_s0", "threshold"] == pytest.approx(-900 + 0.25 * 1783)
    assert not table.loc["invertedpendulum_s0", "learned"] and table.loc["invertedpendulum_s1", "learned"]
    assert table.loc["invertedpendulum_s1", "code"] == "abc1234"


@pytest.mark.slow
def test_the_check_trains_evaluates_and_publishes_a_baseline(tmp_path, monkeypatch):
    monkeypatch.setattr(evidence, "PROFILE", "smoke")
    monkeypatch.setattr(evidence, "TASKS", ("invertedpendulum",))
    status = run_jobs(evidence.jobs([0], steps=200), tmp_path / "out", tmp_path / "results", 1)
    assert status == {"invertedpendulum_s0": "done"}
    published = tmp_path / "results" / "invertedpendulum_s0"
    assert (published / "final.csv").exists() and (published / "done").exists()
    row = evidence.verdict(tmp_path / "results").iloc[0]
    assert row.task == "invertedpendulum" and row.precision == "float32"
    figure = evidence.plot_training(tmp_path / "results")
    assert figure == tmp_path / "results" / evidence.TRAINING_FIGURE and figure.stat().st_size > 10_000
