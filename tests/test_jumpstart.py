"""The jumpstart taken apart (ftlkit.investigations.jumpstart, python -m ftlkit jumpstart) on smoke transfers."""

import pytest
import torch

from ftlkit.__main__ import main
from ftlkit.investigations import jumpstart
from ftlkit.training.experiment import transfer_run
from ftlkit.training.run_dir import RunDir

from conftest import FAST, published_transfer


def smoke_transfer(source, out, target, plan="paper"):
    return transfer_run(
        out,
        source,
        target,
        0.2 if plan == "paper" else None,
        plan=plan,
        profile="smoke",
        overrides={**FAST, "steps": 200},
        progress=False,
    ).path


@pytest.fixture(scope="module")
def walker(smoke_source, tmp_path_factory):
    """A finished smoke transfer to walker2d, a pybullet walker (its reward has terms)."""
    return smoke_transfer(smoke_source, tmp_path_factory.mktemp("jumpstart") / "walker", "walker2d")


def test_the_fresh_agent_is_the_one_the_plan_was_applied_to(walker):
    fresh = jumpstart.fresh_weights(RunDir(walker))
    init = torch.load(walker / "init.pt", weights_only=True)
    assert fresh.keys() == init.keys() and all(torch.equal(fresh[k], init[k]) for k in init)


def test_each_episode_s_reward_terms_sum_to_its_return(walker):
    rows = jumpstart.breakdown(walker, episodes=2)
    assert [(r["agent"], r["episode"]) for r in rows] == [(a, k) for a in jumpstart.AGENTS for k in (0, 1)]
    for row in rows:  # the sums start again at every reset: else the second episode's would not match
        assert sum(row[term] for term in jumpstart.REWARD_TERMS) == pytest.approx(row["return"], abs=1e-6)
        assert 0 < row["mean_abs_action"] <= 1 and 0 <= row["saturated"] <= 1
    assert rows[0]["return"] != rows[2]["return"]  # the transferred agent acts otherwise than the fresh one


def test_the_actor_gain_crosses_each_world_model_with_each_actor(walker):
    rows = jumpstart.actor_gain(walker, steps=20)
    assert [(r["features"], r["actor"]) for r in rows] == [(f, a) for f in jumpstart.AGENTS for a in jumpstart.AGENTS]
    assert all(0 < r["mean_abs_mode"] < 1 and r["hidden_rms"] > 0 and r["pre_tanh_mean"] > 0 for r in rows)
    assert len({r["hidden_rms"] for r in rows}) == 4  # the paper plan moves the actor and the world model


def test_a_transfer_that_moves_nothing_has_two_equal_agents(smoke_source, tmp_path):
    """The scratch plan keeps the target's own initialisation: the fresh and the step-0 agent are one."""
    run = smoke_transfer(smoke_source, tmp_path / "scratch", "walker2d", plan="scratch")
    fresh, transferred = (jumpstart.breakdown(run)[k] for k in (0, 1))
    assert {**fresh, "agent": None} == {**transferred, "agent": None}
    gain = {(r["features"], r["actor"]): r["hidden_rms"] for r in jumpstart.actor_gain(run, steps=20)}
    assert len(set(gain.values())) == 1


def test_a_published_transfer_is_taken_apart_from_its_source_s_weights(smoke_source, walker, tmp_path):
    published = published_transfer(walker, smoke_source, tmp_path)
    assert jumpstart.breakdown(published) == jumpstart.breakdown(walker)
    assert jumpstart.actor_gain(published, steps=20) == jumpstart.actor_gain(walker, steps=20)


def test_a_task_without_reward_terms_has_returns_and_actions_only(smoke_source, tmp_path):
    run = smoke_transfer(smoke_source, tmp_path / "pendulum", "invertedpendulum")
    (row,) = [r for r in jumpstart.breakdown(run) if r["agent"] == "transferred"]
    assert set(row) == {"task", "agent", "episode", "return", "mean_abs_action", "saturated"}


def test_bad_input_is_refused_before_anything_runs(smoke_source, walker, tmp_path, capsys):
    assert main(["jumpstart", "--run", str(smoke_source)]) == 2
    assert "is a source run; a jumpstart needs a transfer" in capsys.readouterr().err
    assert main(["jumpstart", "--run", str(tmp_path / "nothing")]) == 2
    assert "is not a run folder" in capsys.readouterr().err
    assert main(["jumpstart", "--run", str(walker), "--episodes", "0"]) == 2
    assert "episodes: must be a positive integer" in capsys.readouterr().err


def test_the_command_prints_each_agent_s_episodes(walker, capsys):
    assert main(["jumpstart", "--run", str(walker)]) == 0
    out = capsys.readouterr().out
    assert "fresh" in out and "transferred" in out and "electricity" in out and "hidden_rms" in out
