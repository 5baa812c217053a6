"""The learning check (ftlkit.investigations.evidence): its verdict against a random policy and the paper's baseline."""

import pytest

from ftlkit.errors import ConfigError
from ftlkit.investigations import evidence
from ftlkit.investigations.jobs import run_jobs

from conftest import write_final_eval


def test_a_run_learned_when_it_closes_a_quarter_of_the_gap_from_random_to_the_paper(tmp_path):
    # pendulum: random -900, the paper's final baseline 883: the threshold is -900 + 0.25 * 1783 = -454.25
    write_final_eval(tmp_path / "invertedpendulum_s0", "invertedpendulum", [-835, -837], [-890, -910])
    write_final_eval(tmp_path / "invertedpendulum_s1", "invertedpendulum", [-450, -440], [-890, -910])
    table = evidence.verdict(tmp_path).set_index("run")
    assert table.loc["invertedpendulum_s0", "threshold"] == pytest.approx(-900 + 0.25 * 1783)
    assert not table.loc["invertedpendulum_s0", "learned"] and table.loc["invertedpendulum_s1", "learned"]
    assert table.loc["invertedpendulum_s1", "code"] == "abc1234"
    assert evidence.published_threshold("invertedpendulum", tmp_path) == pytest.approx(-900 + 0.25 * 1783)


def test_a_task_without_a_published_run_has_no_threshold(tmp_path):
    write_final_eval(tmp_path / "halfcheetah_s0", "halfcheetah", [-900], [-1100])
    with pytest.raises(ConfigError, match="has no run of 'invertedpendulum'; run `python -m ftlkit evidence run`"):
        evidence.published_threshold("invertedpendulum", tmp_path)


@pytest.mark.slow
def test_the_check_trains_evaluates_and_publishes_a_baseline(tmp_path, monkeypatch):
    monkeypatch.setattr(evidence, "PROFILE", "smoke")
    monkeypatch.setattr(evidence, "TASKS", ("invertedpendulum",))
    status = run_jobs(evidence.jobs([0], steps=200), tmp_path / "out", tmp_path / "results", 1)
    assert status == {"invertedpendulum_s0": "done"}
    published = tmp_path / "results" / "invertedpendulum_s0"
    assert (published / "final.csv").exists() and (published / "done").exists()
    row = evidence.write_summary(tmp_path / "results").iloc[0]
    assert row.task == "invertedpendulum" and row.precision == "float32"
    assert (tmp_path / "results" / evidence.VERDICT_FILE).exists()
    assert (tmp_path / "results" / evidence.TRAINING_FIGURE).stat().st_size > 10_000
