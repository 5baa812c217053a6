"""The walker2d study's set-up (issue 41): two source seeds, the even/odd pairing, paired seeds,
its profile, and the source gate that the study runner enforces."""

import numpy as np
import pandas as pd
import pytest

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.config import profile_path, read_yaml
from ftlkit.study.gate import check_gate, gate_failure, task_balance
from ftlkit.training.episode import Episode
from ftlkit.training.replay import Replay
from ftlkit.training.run_files import DONE_FILE, EVAL_FILE, RunStatus

SECTION = "cpu-walker2d"
GATE = {"task": "halfcheetah", "above": -267, "last": 0.1}


def test_the_study_is_two_sources_8_baselines_and_16_transfers(capsys):
    runs = study.expand(study.GRID, SECTION)
    kinds = [run.kind for run in runs]
    assert (kinds.count("source"), kinds.count("baseline"), kinds.count("transfer"), kinds[-1]) == (2, 8, 16, "report")
    sources = {run.name: run for run in runs if run.kind == "source"}
    assert sorted(sources) == ["source_halfcheetah+hopper_s0", "source_halfcheetah+hopper_s1"]
    assert {(run.tasks, run.steps, run.seed) for run in sources.values()} == {
        (("halfcheetah", "hopper"), 100_000, 0),
        (("halfcheetah", "hopper"), 100_000, 1),
    }
    assert all(run.gate == GATE for run in sources.values())
    transfers = [run for run in runs if run.kind == "transfer"]
    for run in transfers:  # even seeds from source 0, odd from source 1
        (source,) = run.depends_on
        assert source == f"source_halfcheetah+hopper_s{run.seed % 2}"
        assert run.parameters["source"] == sources[source].out
    baselines = sorted(run.seed for run in runs if run.kind == "baseline")
    assert baselines == list(range(8))
    assert {omega: sorted(r.seed for r in transfers if r.omega == omega) for omega in (0.2, 0.0)} == {
        0.2: baselines,
        0.0: baselines,
    }  # every transfer seed has its baseline: paired
    assert {run.steps for run in runs if run.kind in ("baseline", "transfer")} == {50_000}
    assert main(["study", "--profile", SECTION, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("27 runs:") and "transfer   16 runs" in out and "source      2 runs" in out
    assert "after source_halfcheetah+hopper_s1" in out and "gate: halfcheetah above -267" in out
    assert "25.2 run-hours" in out


def test_its_profile_is_cpus_but_for_the_name_and_three_evaluation_episodes():
    cpu, walker = read_yaml(profile_path("cpu"), "profile"), read_yaml(profile_path(SECTION), "profile")
    assert walker == {**cpu, "profile": SECTION, "eval_episodes": 3}


def section(**changes):
    base = {
        "targets": {"walker2d": [["halfcheetah", "hopper"]]},
        "omegas": [0.2],
        "seeds": [0, 1, 2],
        "source_seeds": [0, 1],
        "source_steps": 600,
        "target_steps": 600,
        "baseline": False,
    }
    return {"smoke": {**base, **changes}}


def test_source_seeds_take_turns_by_seed():
    runs = study.expand(section(source_seeds=[3, 5, 7], seeds=[0, 1, 2, 3]), "smoke")
    pairs = [(run.seed, run.depends_on) for run in runs if run.kind == "transfer"]
    assert pairs == [
        (0, ("source_halfcheetah+hopper_s3",)),
        (1, ("source_halfcheetah+hopper_s5",)),
        (2, ("source_halfcheetah+hopper_s7",)),
        (3, ("source_halfcheetah+hopper_s3",)),
    ]


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"source_seed": 0}, "give one of source_seed .an integer. or source_seeds"),
        ({"source_seeds": []}, "source_seeds must be a non-empty list of distinct integers"),
        ({"source_seeds": [0, 0]}, "source_seeds must be a non-empty list of distinct"),
        ({"source_seeds": 1}, "source_seeds must be a non-empty list"),
        ({"source_gate": {"task": "ant", "above": 0}}, "source_gate.task 'ant' is not a task of the source set"),
        ({"source_gate": {"task": "hopper"}}, "source_gate must be a mapping with task, above"),
        ({"source_gate": {"task": "hopper", "above": "high"}}, "source_gate.above must be a number"),
        (
            {"source_gate": {"task": "hopper", "above": 0, "last": 0}},
            r"source_gate.last must be a fraction .* \(0, 1\]",
        ),
        ({"source_gate": {"task": "hopper", "above": 0, "when": 1}}, "source_gate must be a mapping"),
    ],
)
def test_bad_source_keys_are_refused_naming_the_key(changes, message):
    with pytest.raises(ValueError, match=message):
        study.load_grid(section(**changes), "smoke")


def write_source(folder, returns_by_step):
    """A complete source folder whose halfcheetah evaluations return `returns_by_step` (3 episodes each)."""
    folder.mkdir(parents=True)
    rows = [
        (step, task, k, ret if task == "halfcheetah" else 50.0, 10)
        for step, ret in returns_by_step.items()
        for task in ("halfcheetah", "hopper")
        for k in range(3)
    ]
    pd.DataFrame(rows, columns=["step", "task", "episode", "return", "length"]).to_csv(folder / EVAL_FILE, index=False)
    (folder / DONE_FILE).write_text("")
    return folder


def test_the_gate_averages_the_last_tenth_of_the_gate_task(tmp_path):
    # last tenth of 1e5: steps 90,000 to 100,000; the -2000 at 85,000 is outside it
    source = write_source(tmp_path / "s", {85_000: -2000.0, 90_000: -300.0, 95_000: -250.0, 100_000: -200.0})
    assert gate_failure(source, check_gate(GATE, [["halfcheetah", "hopper"]], "grid"), 100_000) is None
    failure = gate_failure(source, {**GATE, "above": -240}, 100_000)
    assert "average -250.0, not above the gate's -240" in failure
    assert "learned" in gate_failure(source, {**GATE, "last": 0.2}, 100_000)  # (-2000 - 300 - 250 - 200) / 4


def test_the_runner_blocks_the_transfers_of_a_source_that_fails_its_gate(tmp_path, capsys):
    runs = [
        run
        for run in study.expand(section(source_gate={"task": "halfcheetah", "above": -267}), "smoke")
        if run.kind != "report"
    ]
    write_source(tmp_path / "source_halfcheetah+hopper_s0", {540: -1200.0, 600: -1100.0})
    write_source(tmp_path / "source_halfcheetah+hopper_s1", {540: -100.0, 600: -50.0})
    (tmp_path / "transfer_walker2d_from_halfcheetah+hopper_w0.2_s1").mkdir()
    (tmp_path / "transfer_walker2d_from_halfcheetah+hopper_w0.2_s1" / DONE_FILE).write_text("")
    status = study.run_study(runs, tmp_path)  # the only run left to execute would be from source s0
    assert status == {
        "source_halfcheetah+hopper_s0": RunStatus.SKIPPED,
        "source_halfcheetah+hopper_s1": RunStatus.SKIPPED,
        "transfer_walker2d_from_halfcheetah+hopper_w0.2_s0": RunStatus.BLOCKED,
        "transfer_walker2d_from_halfcheetah+hopper_w0.2_s1": RunStatus.SKIPPED,
        "transfer_walker2d_from_halfcheetah+hopper_w0.2_s2": RunStatus.BLOCKED,
    }
    out = capsys.readouterr().out
    assert (
        "BLOCKED transfer_walker2d_from_halfcheetah+hopper_w0.2_s0: source source_halfcheetah+hopper_s0 has "
        "not learned: its halfcheetah evaluations over the last 0.1 of its budget average -1150.0"
    ) in out


def test_task_balance_counts_each_tasks_episodes_steps_and_sampled_share(tmp_path):
    folder = tmp_path / "run"
    (folder / "episodes").mkdir(parents=True)
    for i, name in enumerate(["halfcheetah-500", "hopper-10", "halfcheetah-500", "hopper-30"]):
        (folder / "episodes" / f"{i:06d}-{name}.npz").write_bytes(b"")
    (folder / "params.yaml").write_text("replay_sampling: episode\nbatch_length: 20\naction_repeat: 2\n")
    table = task_balance(folder).set_index("task")
    assert table["episodes"].to_dict() == {"halfcheetah": 2, "hopper": 2}
    assert table["env_steps"].to_dict() == {"halfcheetah": 2000, "hopper": 80}
    assert table.loc["hopper", "step_share"] == pytest.approx(80 / 2080)
    # windows: halfcheetah 20 and 20, hopper 11 and 20 -> hopper's share of the sampled steps 31 / 71
    assert table.loc["hopper", "sampled_share"] == pytest.approx(31 / 71)


@pytest.mark.parametrize("sampling", ["episode", "step", "task"])
def test_task_balance_predicts_what_the_replay_samples(tmp_path, sampling):
    """The sampled shares are the replay's own: windows drawn by Replay.sample, their unmasked steps
    counted per task (hopper's observations are 1, halfcheetah's 0), against task_balance's model."""
    length, lengths = 8, {"halfcheetah": [40, 40], "hopper": [3, 5, 12, 20, 2]}
    replay = Replay(tmp_path / "run" / "episodes")
    replay.restore([])
    for task, decisions in [(t, d) for t, ds in lengths.items() for d in ds]:
        replay.add(
            Episode(
                task,
                np.full((decisions + 1, 1), task == "hopper", np.uint8),
                np.zeros((decisions + 1, 1), np.float32),
                np.zeros(decisions + 1, np.float32),
                2 * decisions,
            )
        )
    (tmp_path / "run" / "params.yaml").write_text(
        f"replay_sampling: {sampling}\nbatch_length: {length}\naction_repeat: 2\n"
    )
    rng, sampled = np.random.default_rng(0), {"halfcheetah": 0.0, "hopper": 0.0}
    for _ in range(200):
        batch = replay.sample(50, length, rng, sampling)
        sampled["hopper"] += float((batch["obs"][..., 0] * batch["mask"]).sum())
        sampled["halfcheetah"] += float(((1 - batch["obs"][..., 0]) * batch["mask"]).sum())
    measured = sampled["hopper"] / sum(sampled.values())
    predicted = task_balance(tmp_path / "run").set_index("task").loc["hopper", "sampled_share"]
    assert measured == pytest.approx(predicted, abs=0.02)


def test_the_balance_command_prints_and_writes_the_table(tmp_path, capsys):
    folder = tmp_path / "source"
    (folder / "episodes").mkdir(parents=True)
    for i, name in enumerate(["halfcheetah-500", "hopper-10"]):
        (folder / "episodes" / f"{i:06d}-{name}.npz").write_bytes(b"")
    (folder / "params.yaml").write_text("replay_sampling: episode\nbatch_length: 32\naction_repeat: 2\n")
    assert main(["balance", "--run", str(folder), "--csv", str(tmp_path / "balance.csv")]) == 0
    assert "hopper         1         20" in capsys.readouterr().out
    assert pd.read_csv(tmp_path / "balance.csv")["env_steps"].tolist() == [1000, 20]
    assert main(["balance", "--run", str(tmp_path / "none")]) == 2
    assert "has no episodes/" in capsys.readouterr().err


def test_a_checked_section_loads_again():
    checked = study.load_grid(study.GRID, "cpu-halfcheetah")  # written with source_seed: 0
    assert checked["source_seeds"] == [0] and "source_seed" not in checked
    assert study.load_grid({"again": checked}, "again") == checked


def test_task_losses_give_each_tasks_terms_and_reward_scale_and_touch_nothing(smoke_source):
    from ftlkit.study.gate import task_losses
    from ftlkit.training.replay import load_episode

    before = sorted((p.name, p.stat().st_mtime_ns) for p in smoke_source.rglob("*"))
    table = task_losses(smoke_source, batches=2).set_index("task")
    assert list(table.index) == ["hopper", "invertedpendulum"]
    assert table.notna().all().all() and (table["policy_std"] > 0).all() and (table["kl"] >= 0).all()
    rewards = [load_episode(p).reward[1:] for p in sorted((smoke_source / "episodes").glob("*invertedpendulum*"))]
    assert table.loc["invertedpendulum", "reward_mean"] == pytest.approx(np.concatenate(rewards).mean())
    assert sorted((p.name, p.stat().st_mtime_ns) for p in smoke_source.rglob("*")) == before
    assert main(["balance", "--run", str(smoke_source), "--losses", "-1"]) == 2


def test_task_losses_repeat_their_table(smoke_source):
    from ftlkit.study.gate import task_losses

    pd.testing.assert_frame_equal(task_losses(smoke_source, batches=1), task_losses(smoke_source, batches=1))
