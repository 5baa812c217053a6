"""Learning curves, bootstrap intervals and the transfer metrics (ftlkit.analysis), on hand-made run folders."""

import math

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from scipy import stats

from ftlkit import analysis as A
from ftlkit.analysis.intervals import pooled_iqm

from analysis_runs import SHAPE, STEPS, WINDOW, evals, root, write_run  # noqa: F401 (fixtures)


def test_learning_curves(evals):
    curves = A.learning_curves(evals)
    base = curves[(curves["group"] == "baseline") & (curves["target"] == "hopper")]
    last = base[base["step"] == 50_000].iloc[0]
    assert (last["mean"], last["std"], last["n_seeds"]) == (50, 10, 3)
    assert "transfer ω=0.2 (2 tasks)" in set(curves["group"]) and "transfer ω=0.0 (2 tasks)" in set(curves["group"])
    assert base["step"].tolist() == STEPS


def test_plot_learning_curves_one_axes_per_target(evals):
    fig = A.plot_learning_curves(evals)
    try:
        assert isinstance(fig, matplotlib.figure.Figure)
        assert [ax.get_title() for ax in fig.axes] == ["HalfCheetah", "Hopper"]
        labels = {text.get_text() for text in fig.axes[1].get_legend().get_texts()}
        assert labels == {"baseline", "transfer ω=0.2 (2 tasks)", "transfer ω=0.0 (2 tasks)"}
    finally:
        plt.close(fig)
    fig = A.plot_learning_curves(evals, targets=["hopper"], omegas=[0.2])
    try:
        (ax,) = fig.axes
        assert len(ax.get_lines()) == 2 + 3 + 3  # the two means and each condition's 3 seeds
        assert (ax.get_xlabel(), ax.get_ylabel()) == ("environment steps", "episode return")
        seed_lines = [line.get_ydata().tolist() for line in ax.get_lines() if line.get_linewidth() < 1]
        assert [0, 0, 0, 0, 40] in seed_lines and [120, 120, 120, 120, 160] in seed_lines  # baseline s0, transfer s2
    finally:
        plt.close(fig)
    fig = A.plot_learning_curves(evals, targets=["hopper"], omegas=[0.2], per_seed=False)
    try:
        assert len(fig.axes[0].get_lines()) == 2
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="targets"):
        A.plot_learning_curves(evals, targets=["ant"])


def test_interval_is_seeded_and_stratified():
    values = [1.0, 2.0, 3.0, 10.0]
    low, high = A.interval([values], A.STATISTICS["mean"], n_boot=2000, seed=3)
    assert (low, high) == A.interval([values], A.STATISTICS["mean"], n_boot=2000, seed=3)
    assert 1 <= low <= np.mean(values) <= high <= 10
    many = np.arange(20.0) ** 2
    assert A.interval([many], A.iqm, n_boot=500, seed=4) != A.interval([many], A.iqm, n_boot=500, seed=5)
    assert all(math.isnan(v) for v in A.interval([[5.0]], A.STATISTICS["mean"], n_boot=100))  # one seed: none
    assert A.iqm([1, 2, 3, 4, 100, 0, 2, 3]) == pytest.approx(np.mean([2, 2, 3, 3]))
    # stratified: each sample resampled on its own, so an interval of two constant samples is a point
    assert A.interval([[1.0, 1.0], [3.0, 3.0]], pooled_iqm, n_boot=200) == (2.0, 2.0)
    with pytest.raises(ValueError, match="ci"):
        A.interval([values], A.iqm, ci=1.5)
    with pytest.raises(ValueError, match="n_boot"):
        A.interval([values], A.iqm, n_boot=0)


def test_probability_of_improvement():
    assert A.probability_of_improvement(np.array([2.0, 3.0]), np.array([1.0, 2.0])) == 0.875  # 3 wins, 1 tie
    assert A.probability_of_improvement(np.array([0.0]), np.array([1.0, 2.0])) == 0.0
    batched = A.probability_of_improvement(np.array([[2.0, 3.0], [0.0, 0.0]]), np.array([[1.0, 2.0], [1.0, 2.0]]))
    assert batched.tolist() == [0.875, 0.0]  # the bootstrap's batches along the first axis


def test_transfer_metrics_table(evals):
    table = A.transfer_metrics_table(evals[evals["target"] == "hopper"], window=WINDOW, n_boot=500)
    assert list(table["label"]) == ["transfer ω=0.0 (2 tasks)", "transfer ω=0.2 (2 tasks)", "baseline"]
    t = table[table["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    assert (t["jumpstart"], t["auc"], t["final"], t["n_seeds"], t["seeds"]) == (100, 115, 130, 3, "0 1 2")
    # finals 120, 130, 140: a t interval of 130 ± t(2) 10 / sqrt(3)
    half = stats.t.ppf(0.975, 2) * 10 / math.sqrt(3)
    assert (t["final_low"], t["final_high"]) == pytest.approx((130 - half, 130 + half)) and t["interval"] == "t"
    # AUC 115 against the baseline's 15 (paired: 100 a seed) over the baseline's AUC above its first return (15 - 10)
    assert t["transfer_gain"] == pytest.approx(100 / 5)
    # threshold: the baseline's mean final, 30; transfer seeds reach it at their first evaluation
    assert (t["threshold"], t["time_to_threshold"], t["reached"], t["time_to_threshold_median"]) == (
        30,
        10_000,
        3,
        10_000,
    )
    assert (t["time_to_threshold_low"], t["time_to_threshold_high"]) == (10_000, 10_000)
    assert t["negative_transfer"] == ""
    base = table[table["label"] == "baseline"].iloc[0]
    assert math.isnan(base["transfer_gain"])
    assert (base["time_to_threshold"], base["reached"]) == (50_000, 3)  # each seed's last evaluation
    strict = A.transfer_metrics_table(
        evals[evals["target"] == "hopper"], window=WINDOW, thresholds={"hopper": 155}, n_boot=100
    )
    s = strict[strict["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    # only seed 2 reaches 155 (at 50k: 160); the other two are censored at the budget, 50k
    assert (s["time_to_threshold"], s["reached"]) == (50_000, 1) and math.isnan(s["time_to_threshold_median"])
    iqm = A.transfer_metrics_table(evals[evals["target"] == "hopper"], window=WINDOW, n_boot=200, statistic="iqm")
    assert iqm["interval"].tolist() == ["percentile bootstrap"] * 3
    with pytest.raises(ValueError, match="statistic"):
        A.transfer_metrics_table(evals, statistic="median")


def test_a_seed_that_never_reaches_the_threshold_counts_its_budget(tmp_path):
    """Seed 0 reaches 100 at 10k, seeds 1 and 2 never: conditioned on success the time was 10k; censored
    at the 50k budget it is (10k + 50k + 50k) / 3, and the Kaplan-Meier median is not reached."""
    for seed, returns in enumerate([[100] * 5, [0] * 5, [0] * 5]):
        write_run(
            tmp_path, f"transfer_s{seed}", "transfer", ["hopper"], seed, returns, omega=0.2, source_tasks=["walker2d"]
        )
    for seed in range(3):
        write_run(tmp_path, f"baseline_s{seed}", "baseline", ["hopper"], seed, [0, 0, 0, 100, 100])
    table = A.transfer_metrics_table(A.load_evals(tmp_path), window=WINDOW, thresholds={"hopper": 100})
    t = table[table["kind"] == "transfer"].iloc[0]
    assert (t["time_to_threshold"], t["reached"]) == (pytest.approx(110_000 / 3), 1)
    assert math.isnan(t["time_to_threshold_median"])
    assert 0 <= t["time_to_threshold_low"] < t["time_to_threshold"] < t["time_to_threshold_high"] <= 50_000
    base = table[table["kind"] == "baseline"].iloc[0]  # every baseline seed reaches it at 40k
    assert (base["time_to_threshold"], base["reached"], base["time_to_threshold_median"]) == (40_000, 3, 40_000)
    budget = np.full(3, 50_000.0)
    assert A.transfer_metrics.median_time(np.array([10_000, 20_000, math.nan]), budget) == 20_000
    assert A.transfer_metrics.median_time(np.array([math.nan] * 3), budget) != A.transfer_metrics.median_time(
        np.array([math.nan] * 3), budget
    )  # NaN: none reach it


def test_negative_transfer_is_flagged_by_the_paired_test(root):
    for seed in range(7):  # a transfer far below the baseline at every evaluation, 7 seeds: the floor 2 / 128
        if seed >= 3:
            write_run(root, f"baseline/hopper/s{seed}", "baseline", ["hopper"], seed, [r + 10 * seed for r in SHAPE])
        write_run(
            root,
            f"transfer/w0.5/hopper/s{seed}",
            "transfer",
            ["hopper"],
            seed,
            [-100 + seed] * 5,
            omega=0.5,
            source_tasks=["halfcheetah", "walker2d"],
        )
    evals = A.load_evals(root)
    hopper = evals[evals["target"] == "hopper"]
    table = A.transfer_metrics_table(hopper, window=WINDOW, n_boot=100)
    row = table[table["label"] == "transfer ω=0.5 (2 tasks)"].iloc[0]
    comparisons = A.comparisons_table(hopper, window=WINDOW)
    own = comparisons[(comparisons["label"] == row["label"]) & (comparisons["against"] == "baseline")]
    # the 7 seeds' differences all below 0: p = 2 / 2^7. Holm's families: the jumpstart's 5 comparisons (omega 0,
    # 0.2 and 0.5 against the baseline, 0.2 and 0.5 against omega 0; the others at p 0.25, 3 seeds), and the 10
    # of AUC and final together
    assert own["metric"].tolist() == ["jumpstart", "auc", "final"] and own["p"].tolist() == [2 / 128] * 3
    assert own["p_holm"].tolist() == pytest.approx([5 * 2 / 128, 10 * 2 / 128, 10 * 2 / 128])
    assert comparisons.groupby("metric")["family"].first().to_dict() == {"auc": 10, "final": 10, "jumpstart": 5}
    assert row["negative_transfer"] == ""  # Holm's 0.078 and 0.16 are not below 0.05: not shown
    assert row["reached"] == 0 and row["time_to_threshold"] == 50_000
    good = table[table["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    assert good["negative_transfer"] == ""
    assert len(comparisons[comparisons["label"] == row["label"]]) == 6  # against the baseline and omega 0, 3 each
    alone = hopper[(hopper["kind"] == "baseline") | (hopper["omega"] == 0.5)]  # the one comparison of each metric
    assert A.comparisons_table(alone, window=WINDOW)["p_holm"].tolist() == pytest.approx([2 / 128, 4 / 128, 4 / 128])
    flagged = A.transfer_metrics_table(alone, window=WINDOW)
    assert flagged.loc[flagged["kind"] == "transfer", "negative_transfer"].item() == "jumpstart, auc, final"


def test_aggregate_metrics_and_performance_profile(evals):
    aggregate = A.aggregate_metrics(evals, window=WINDOW, n_boot=300)
    assert list(aggregate["label"]) == ["transfer ω=0.0 (2 tasks)", "transfer ω=0.2 (2 tasks)", "baseline"]
    t = aggregate[aggregate["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    # hopper's baseline mean final is 30: finals 120, 130, 140 score 4, 4.33, 4.67; their IQM 4.33
    assert t["iqm_score"] == pytest.approx(130 / 30) and t["iqm_score_low"] <= t["iqm_score"] <= t["iqm_score_high"]
    assert (t["poi_baseline"], t["poi_omega0"], t["targets"], t["n_runs"]) == (1.0, 1.0, "hopper", 3)
    base = aggregate[aggregate["label"] == "baseline"].iloc[0]
    assert base["targets"] == "halfcheetah+hopper" and base["n_runs"] == 5
    profile = A.performance_profile(evals, window=WINDOW, taus=[0.0, 1.0, 4.2], n_boot=300)
    fractions = profile[profile["label"] == "transfer ω=0.2 (2 tasks)"]["fraction"].tolist()
    assert fractions == pytest.approx([1, 1, 2 / 3])
    fig = A.plot_performance_profile(profile)
    try:
        assert fig.axes[0].get_xlabel().startswith("final return")
    finally:
        plt.close(fig)


def test_a_re_render_gives_byte_identical_tables(root, tmp_path):
    outputs = []
    for attempt in range(2):
        tables = A.report_tables(A.load_evals(root), window=WINDOW, n_boot=300, seed=7)
        folder = tmp_path / f"render{attempt}"
        folder.mkdir()
        for name, table in tables.items():
            table.to_csv(folder / f"{name}.csv", index=False)
        outputs.append({p.name: p.read_bytes() for p in sorted(folder.iterdir())})
    assert outputs[0] == outputs[1] and "transfer_metrics.csv" in outputs[0]
    other = A.report_tables(A.load_evals(root), window=WINDOW, n_boot=300, seed=8)["transfer_metrics"]
    assert not other.equals(pd.read_csv(tmp_path / "render0" / "transfer_metrics.csv"))  # the seed matters


def test_format_intervals_and_scale_note(evals):
    table = pd.DataFrame(
        {"label": ["a", "b"], "m": [1.25, math.nan], "m_low": [1.0, math.nan], "m_high": [2.0, math.nan]}
    )
    assert A.format_intervals(table, ["m"], keep=["label"])["m"].tolist() == ["1.2 [1.0, 2.0]", ""]
    runs = A.load_runs(evals["run"].iloc[0].rsplit("/baseline", 1)[0])
    note = A.scale_note(runs)  # hopper: 3 seeds a condition; halfcheetah's baseline: 2
    assert note.startswith(
        "Profile test: target runs of 50,000 environment steps (the paper: 1,000,000), "
        "2 to 3 seeds a condition (0, 1, 2; the paper: 3)"
    )
    assert "not the paper's scale" in note
    hopper = A.scale_note(runs[runs["target"] != "halfcheetah"])
    assert "1,000,000), 3 seeds (0, 1, 2; the paper: 3)" in hopper
