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
        write_run(
            tmp_path,
            f"transfer_ip_s{seed}",
            "transfer",
            ["invertedpendulum"],
            seed,
            [-50 + offset / 2] * 5,
            omega=0.2,
            source_tasks=SOURCES,
        )
        write_run(tmp_path, f"baseline_hopper_s{seed}", "baseline", ["hopper"], seed, [0] * 5)
        write_run(
            tmp_path,
            f"transfer_hopper_s{seed}",
            "transfer",
            ["hopper"],
            seed,
            [10] * 5,
            omega=0.2,
            source_tasks=SOURCES,
        )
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


def _render_tables(evals, root, **thresholds):
    """The two tables of a rendered report that `finding` and `power` read, written under root/tables."""
    metrics = A.transfer_metrics_table(evals, window=WINDOW, thresholds=thresholds or None, n_boot=200)
    comparisons = A.comparisons_table(evals, window=WINDOW)
    (root / "tables").mkdir(exist_ok=True)
    metrics.to_csv(root / "tables" / "transfer_metrics.csv", index=False)
    comparisons.to_csv(root / "tables" / "comparisons.csv", index=False)
    return metrics, comparisons


def test_the_finding_is_the_transfer_metrics_and_the_paired_comparisons_as_markdown(evals, tmp_path, capsys):
    ip = evals[evals["target"] == "invertedpendulum"]
    metrics, comparisons = _render_tables(ip, tmp_path, invertedpendulum=-45)
    lines = A.finding_table(metrics).splitlines()
    assert lines[0].split(" | ")[:2] == ["| condition", "seeds"] and len(lines) == 2 + len(metrics)
    assert all(line.count("|") == lines[0].count("|") for line in lines)
    transfer, baseline = (
        next(line for line in lines if line.startswith(f"| {kind} |")).split(" | ") for kind in ("ω 0.2", "baseline")
    )
    assert transfer[4] == "-50 [-75, -25]"  # finals -60, -50, -40: -50 ± t(2) 10 / sqrt(3)
    # only the seed at -40 reaches -45, at its first evaluation (10k); the others count their budget, 50k; its
    # t interval (± 57,000) cut to [0, the budget]
    assert transfer[5] == "36,667 [0, 50,000] (1 of 3) |"
    assert baseline[5] == "50,000 [50,000, 50,000] (0 of 3) |"
    assert baseline[2] == "0 [-50, 50]"  # the baseline's jumpstart: -20, 0, 20
    (compared,) = A.comparison_finding(comparisons).splitlines()[2:]  # the transfer against the baseline
    # per seed -60 - -120, -50 - -100, -40 - -80: 60, 50, 40, all of one sign, so p is the floor 2 / 2^3;
    # Holm's family of AUC and final holds 2 comparisons
    assert compared.split(" | ")[:4] == ["| ω 0.2", "baseline", "0-2", "0.25"]  # all paired: no test column
    assert compared.split(" | ")[-2:] == ["50 [25, 75]", "0.25 (0.50) |"]
    (untested,) = A.comparison_finding(comparisons.assign(p=float("nan"))).splitlines()[2:]
    assert untested.endswith("] |  |")  # no p to give (one pair): an empty cell, not " ()"
    several = A.finding_table(pd.concat([metrics, metrics.assign(target="hopper")])).splitlines()
    assert several[0].startswith("| target | condition")  # two targets: each row names its own
    from ftlkit.__main__ import main

    assert main(["finding", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert out.out == A.finding_table(metrics) + "\n\n" + A.comparison_finding(comparisons) + "\n" and not out.err


def test_finding_and_power_refuse_a_folder_that_is_not_a_study_or_has_one_seed(evals, tmp_path, capsys):
    from ftlkit.__main__ import main

    empty = tmp_path / "empty"
    empty.mkdir()
    for command in (["finding"], ["power", "--simulations", "20"]):
        assert main([*command, "--root", str(empty)]) == 2
        assert "holds no complete run folder" in capsys.readouterr().err
        assert main([*command, "--root", str(tmp_path)]) == 2  # a study whose report is not rendered
        assert "render its report first" in capsys.readouterr().err
    one = tmp_path / "one"
    write_run(one, "baseline", "baseline", ["hopper"], 0, [0] * 5)
    write_run(one, "transfer", "transfer", ["hopper"], 0, [10] * 5, omega=0.2, source_tasks=SOURCES)
    _render_tables(A.load_evals(one), one)
    for command in (["finding"], ["power", "--simulations", "20"]):
        assert main([*command, "--root", str(one)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: root:") and "every condition has 1 seed" in err and len(err.splitlines()) == 1


def test_conditions_that_share_no_seed_are_compared_unpaired_and_say_so(tmp_path, capsys):
    for seed in range(3):
        write_run(tmp_path, f"baseline_s{seed}", "baseline", ["hopper"], seed, [10 * seed] * 5)
        write_run(
            tmp_path,
            f"transfer_s{seed + 3}",
            "transfer",
            ["hopper"],
            seed + 3,
            [100 + seed] * 5,
            omega=0.2,
            source_tasks=SOURCES,
        )
    _, comparisons = _render_tables(A.load_evals(tmp_path), tmp_path)
    assert set(comparisons["test"]) == {"unpaired permutation"}
    assert comparisons["p"].tolist() == [2 / 20] * 3  # every transfer run above every baseline run: 2 / C(6, 3)
    from ftlkit.__main__ import main

    assert main(["finding", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "| ω 0.2 | baseline | unpaired | 3-5 against 0-2 | 0.10 |" in out.out
    assert out.err == (
        "note: transfer ω=0.2 (2 tasks) against baseline (hopper) shares no seed (3 4 5 against "
        "0 1 2): compared unpaired (unpaired permutation test)\n"
    )
    assert main(["power", "--root", str(tmp_path), "--simulations", "50"]) == 0
    out = capsys.readouterr()
    assert "unpaired" in out.err and "| hopper | transfer ω=0.2 (2 tasks) | baseline | final | 3 |" in out.out
