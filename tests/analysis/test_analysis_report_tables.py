"""The report's aggregates and scale note on hand-made run folders: a baseline below zero, several episodes."""
import pandas as pd
import pytest

from ftlkit import analysis as A
from ftlkit import paper

from analysis_runs import write_run

SOURCES = ["halfcheetah", "inverteddoublependulum"]
WINDOW = 20_000  # final window: steps 40k and 50k


@pytest.fixture
def evals(tmp_path):
    """invertedpendulum (swing-up: poor play scores below zero): baseline finals -120, -100, -80 (mean -100),
    transfer finals -60, -50, -40; hopper: a baseline at 0, which no score can be relative to."""
    for seed, offset in enumerate((-20, 0, 20)):
        write_run(tmp_path, f"baseline_ip_s{seed}", "baseline", ["invertedpendulum"], seed, [-100 + offset] * 5)
        write_run(tmp_path, f"transfer_ip_s{seed}", "transfer", ["invertedpendulum"], seed, [-50 + offset / 2] * 5,
                  omega=0.2, source_tasks=SOURCES)
        write_run(tmp_path, f"baseline_hopper_s{seed}", "baseline", ["hopper"], seed, [0] * 5)
        write_run(tmp_path, f"transfer_hopper_s{seed}", "transfer", ["hopper"], seed, [10] * 5, omega=0.2,
                  source_tasks=SOURCES)
    return A.load_evals(tmp_path)


def test_a_baseline_below_zero_still_scores_runs(evals):
    per_run = A.normalised_final(A.per_run_metrics(evals, window=WINDOW))
    transfer = per_run[(per_run["kind"] == "transfer") & (per_run["task"] == "invertedpendulum")]
    # 1 + (final - b) / |b| with b = -100: finals -60, -50, -40 score 1.4, 1.5, 1.6
    assert sorted(transfer["score"]) == pytest.approx([1.4, 1.5, 1.6])
    baseline = per_run[(per_run["kind"] == "baseline") & (per_run["task"] == "invertedpendulum")]
    assert sorted(baseline["score"]) == pytest.approx([0.8, 1.0, 1.2])
    assert per_run.loc[per_run["task"] == "hopper", "score"].isna().all()  # b = 0


def test_the_aggregates_iqm_column_is_filled(evals):
    aggregate = A.aggregate_metrics(evals, window=WINDOW, n_boot=300)
    row = aggregate[aggregate["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    assert row["score_targets"] == "invertedpendulum" and row["targets"] == "hopper+invertedpendulum"
    assert row["iqm_score"] == pytest.approx(1.5)
    assert row["iqm_score_low"] <= row["iqm_score"] <= row["iqm_score_high"]
    profile = A.performance_profile(evals, window=WINDOW, taus=[1.0, 1.45], n_boot=300)
    fractions = profile[profile["label"] == "transfer ω=0.2 (2 tasks)"]["fraction"].tolist()
    assert fractions == pytest.approx([1, 2 / 3])


def test_the_scale_note_names_episodes_that_depart_from_the_protocol(evals):
    runs = A.load_runs(evals["run"].iloc[0].rsplit("/", 1)[0])
    note = A.scale_note(runs, evals)  # write_run records 2 episodes per evaluation
    assert f"Each evaluation averages 2 episodes, where the paper's protocol has {paper.EVAL_EPISODES}" in note
    assert note.endswith("This is not the paper's scale: its numbers do not compare with the paper's.")
    single = evals.assign(episodes=paper.EVAL_EPISODES)
    assert "episodes" not in A.scale_note(runs, single) and A.scale_note(runs, single) == A.scale_note(runs)


def test_the_finding_is_the_transfer_metrics_as_markdown(evals, tmp_path, capsys):
    ip = evals[evals["target"] == "invertedpendulum"]
    metrics = A.transfer_metrics_table(ip, window=WINDOW, thresholds={"invertedpendulum": -45}, n_boot=200)
    lines = A.finding_table(metrics).splitlines()
    assert lines[0].split(" | ")[:2] == ["| condition", "seeds"] and len(lines) == 2 + len(metrics)
    assert all(line.count("|") == lines[0].count("|") for line in lines)
    transfer, baseline = (next(line for line in lines if line.startswith(f"| {kind} |")).split(" | ")
                          for kind in ("ω 0.2", "baseline"))
    row = metrics[metrics["kind"] == "transfer"].iloc[0]
    assert transfer[4] == f"{row['final']:,.0f} [{row['final_low']:,.0f}, {row['final_high']:,.0f}]" == "-50 [-60, -40]"
    assert transfer[5] == "10,000 (2 of 3 never)"  # only the seed at -40 reaches -45, at its first evaluation
    assert transfer[6].startswith("1.00 [")  # every transfer run ends above every baseline run
    assert baseline[5] == "(3 of 3 never)"
    several = A.finding_table(pd.concat([metrics, metrics.assign(target="hopper")])).splitlines()
    assert several[0].startswith("| target | condition")  # two targets: each row names its own
    from ftlkit.__main__ import main
    (tmp_path / "tables").mkdir()
    metrics.to_csv(tmp_path / "tables" / "transfer_metrics.csv", index=False)
    assert main(["finding", "--root", str(tmp_path)]) == 0
    assert capsys.readouterr().out.splitlines() == lines
    assert main(["finding", "--root", str(tmp_path / "tables")]) == 2
    assert "render its report first" in capsys.readouterr().err
