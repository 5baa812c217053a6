"""Tests of ftlkit.analysis on hand-made run folders whose answers are known by hand."""

import math
import subprocess
import sys

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
import yaml

from ftlkit import analysis as A
from ftlkit.analysis.intervals import _pooled_iqm

STEPS = [10_000, 20_000, 30_000, 40_000, 50_000]
BUDGET = 50_000
WINDOW = 20_000  # final window: steps 40k and 50k
SHAPE = [0, 0, 0, 0, 40]  # a non-linear curve, so that AUC (5) differs from the mean (8)


def write_run(root, name, kind, tasks, seed, returns, omega=None, source_tasks=None, done=True, plan=None,
              omega_dynamics=None):
    """A run folder as the training code writes it; each step has 2 episodes at return ± 1."""
    folder = root / name
    folder.mkdir(parents=True)
    transfer = kind == "transfer"
    params = {
        "kind": kind, "tasks": tasks, "seed": seed, "steps": BUDGET, "omega": omega,
        "omega_dynamics": omega_dynamics, "plan": (plan or "paper") if transfer else None,
        "source": str(root / "source") if transfer else None, "source_tasks": source_tasks, "profile": "test",
    }
    (folder / "params.yaml").write_text(yaml.safe_dump(params))
    rows = [
        {"step": step, "task": task, "episode": ep, "return": r + (2 * ep - 1), "length": 1000}
        for task in tasks
        for step, r in zip(STEPS, returns)
        for ep in (0, 1)
    ]
    pd.DataFrame(rows).to_csv(folder / "eval.csv", index=False)
    if done:
        (folder / "done").touch()
    return folder


@pytest.fixture
def root(tmp_path):
    """hopper: 3 baseline seeds, 3 transfer seeds at omega 0.2 and 0.0 (2 sources); halfcheetah: 2 baselines."""
    sources = ["halfcheetah", "walker2d"]
    for seed in range(3):
        base = [r + 10 * seed for r in SHAPE]  # overall 8/18/28, final 20/30/40, AUC 5/15/25
        write_run(tmp_path, f"baseline/hopper/s{seed}", "baseline", ["hopper"], seed, base)
        write_run(tmp_path, f"transfer/w0.2/hopper/s{seed}", "transfer", ["hopper"], seed,
                  [r + 100 for r in base], omega=0.2, source_tasks=sources)
        write_run(tmp_path, f"transfer/w0.0/hopper/s{seed}", "transfer", ["hopper"], seed,
                  [r + 50 for r in base], omega=0.0, source_tasks=sources)
    # an unfinished transfer seed with huge returns: must not count by default
    write_run(tmp_path, "transfer/w0.2/hopper/s3", "transfer", ["hopper"], 3, [1000] * 5,
              omega=0.2, source_tasks=sources, done=False)
    for seed, value in enumerate([5, 15]):
        write_run(tmp_path, f"baseline/halfcheetah/s{seed}", "baseline", ["halfcheetah"], seed, [value] * 5)
    write_run(tmp_path, "source", "source", sources, 0, [1, 2, 3, 4, 5])
    return tmp_path


@pytest.fixture
def evals(root):
    return A.load_evals(root)


def cell(numeric, **where):
    """The single row of a long table matching where."""
    mask = np.logical_and.reduce([numeric[k] == v for k, v in where.items()])
    (index,) = np.flatnonzero(mask)
    return numeric.iloc[index]


# ---------------------------------------------------------------- loading


def test_load_runs_columns_and_completeness(root):
    runs = A.load_runs(root)
    assert list(runs.columns) == A.RUN_COLUMNS
    assert len(runs) == 3 * 3 + 2 + 1
    source = runs[runs["kind"] == "source"].iloc[0]
    assert source["target"] == "halfcheetah+walker2d" and source["n_sources"] == 0 and source["source_tasks"] == ""
    assert math.isnan(source["omega"])
    transfer = runs[runs["kind"] == "transfer"]
    assert set(transfer["source_tasks"]) == {"halfcheetah+walker2d"} and set(transfer["n_sources"]) == {2}
    assert set(transfer["omega"]) == {0.0, 0.2}
    assert len(A.load_runs(root, complete_only=False)) == len(runs) + 1


def test_load_evals_averages_episodes(evals):
    assert len(evals) == len(evals.drop_duplicates(["run", "task", "step"]))
    base0 = evals[(evals["kind"] == "baseline") & (evals["target"] == "hopper") & (evals["seed"] == 0)]
    assert base0["return"].tolist() == SHAPE  # episodes r-1 and r+1 average to r
    assert set(base0["episodes"]) == {2}
    source = evals[evals["kind"] == "source"]
    assert sorted(set(source["task"])) == ["halfcheetah", "walker2d"] and len(source) == 10


def test_load_rejects_bad_inputs(tmp_path):
    with pytest.raises(ValueError, match="root"):
        A.load_runs(tmp_path / "missing")
    write_run(tmp_path, "bad", "baseline", ["hopper", "ant"], 0, SHAPE)
    with pytest.raises(ValueError, match="exactly one task"):
        A.load_runs(tmp_path)


def test_empty_root_gives_empty_frames(tmp_path):
    assert A.load_runs(tmp_path).empty and A.load_evals(tmp_path).empty


# ---------------------------------------------------------------- per-run metrics


def test_overall_and_final_per_run(evals):
    hopper_base = evals[(evals["kind"] == "baseline") & (evals["target"] == "hopper")]
    overall = A.overall_performance(hopper_base).sort_values("seed")["overall"].tolist()
    final = A.final_performance(hopper_base, window=WINDOW).sort_values("seed")["final"].tolist()
    assert overall == [8, 18, 28]
    assert final == [20, 30, 40]  # mean of steps 40k and 50k
    with pytest.raises(ValueError, match="window"):
        A.final_performance(hopper_base, window=0)


def test_jumpstart_auc_time_to_threshold(evals):
    hopper = evals[evals["target"] == "hopper"]
    js = A.jumpstart(hopper, first_k=1)
    t02 = js[(js["kind"] == "transfer") & (js["omega"] == 0.2)].sort_values("seed")
    assert t02["jumpstart_return"].tolist() == [100, 110, 120]
    assert t02["jumpstart"].tolist() == [90, 100, 110]  # minus the baseline mean 10
    base = js[js["kind"] == "baseline"].sort_values("seed")
    assert base["jumpstart"].tolist() == [-10, 0, 10]
    js3 = A.jumpstart(hopper, first_k=3)
    assert js3[js3["kind"] == "baseline"].sort_values("seed")["jumpstart_return"].tolist() == [0, 10, 20]

    auc = A.area_under_curve(hopper)
    assert auc[auc["kind"] == "baseline"].sort_values("seed")["auc"].tolist() == [5, 15, 25]
    assert auc[(auc["kind"] == "transfer") & (auc["omega"] == 0.2)].sort_values("seed")["auc"].tolist() == [105, 115, 125]

    ttt = A.time_to_threshold(hopper, threshold=50)
    base_ttt = ttt[ttt["kind"] == "baseline"].sort_values("seed")["time_to_threshold"].tolist()
    assert math.isnan(base_ttt[0]) and base_ttt[1:] == [50_000, 50_000]
    t02_ttt = ttt[(ttt["kind"] == "transfer") & (ttt["omega"] == 0.2)].sort_values("seed")["time_to_threshold"]
    assert t02_ttt.tolist() == [10_000, 10_000, 10_000]
    with pytest.raises(ValueError, match="first_k"):
        A.jumpstart(hopper, first_k=0)


# ---------------------------------------------------------------- tables


def test_paper_table_numeric_and_strings(evals):
    numeric = A.paper_table_numeric(evals, omega=0.2)
    t = cell(numeric, target="hopper", column="2 Tasks")
    assert (t["mean"], t["std"], t["n_seeds"], t["steps"]) == (118, 10, 3, BUDGET)
    b = cell(numeric, target="hopper", column="Baseline")
    assert (b["mean"], b["std"]) == (18, 10)
    # the authors' pooled std: over all 15 returns of the 3 baseline seeds (ddof=0)
    assert b["pooled_std"] == pytest.approx(math.sqrt(4840 / 15))
    assert b["pooled_std"] != pytest.approx(b["std"])

    table = A.paper_table(evals, omega=0.2)
    assert list(table.index) == ["halfcheetah", "hopper"] and list(table.columns) == ["2 Tasks", "Baseline"]
    assert table.loc["hopper", "2 Tasks"] == "118 ± 10"
    assert table.loc["hopper", "Baseline"] == "18 ± 10"
    assert table.loc["halfcheetah", "Baseline"] == "10 ± 7"  # std of 5, 15 with ddof=1 = 7.07
    assert table.loc["halfcheetah", "2 Tasks"] == ""
    pooled = A.paper_table(evals, omega=0.2, std="pooled_std")
    assert pooled.loc["hopper", "Baseline"] == "18 ± 18"
    assert pooled.loc["halfcheetah", "Baseline"] == "10 ± 5"


def test_final_table_and_omega_zero(evals):
    final = A.paper_table(evals, omega=0.2, metric="final", window=WINDOW)
    assert final.loc["hopper", "2 Tasks"] == "130 ± 10" and final.loc["hopper", "Baseline"] == "30 ± 10"
    zero = A.paper_table(evals, omega=0.0)
    assert zero.loc["hopper", "2 Tasks"] == "68 ± 10"
    with pytest.raises(ValueError, match="metric"):
        A.paper_table(evals, omega=0.2, metric="best")
    with pytest.raises(ValueError, match="omega"):
        A.paper_table(evals, omega=2.0)


def test_incomplete_runs_only_when_asked(root):
    everything = A.load_evals(root, complete_only=False)
    t = cell(A.paper_table_numeric(everything, omega=0.2), target="hopper", column="2 Tasks")
    assert t["n_seeds"] == 4 and t["mean"] == (108 + 118 + 128 + 1000) / 4


def test_pooled_std_function(evals):
    pooled = A.pooled_std(evals[evals["target"] == "hopper"])
    base = pooled[pooled["kind"] == "baseline"]["pooled_std"].item()
    assert base == pytest.approx(math.sqrt(4840 / 15))


def test_two_conditions_in_one_cell_are_refused(root):
    write_run(root, "transfer/other/hopper/s0", "transfer", ["hopper"], 0, SHAPE, omega=0.2,
              source_tasks=["ant", "walker2d"])
    with pytest.raises(ValueError, match="several conditions"):
        A.paper_table(A.load_evals(root), omega=0.2)


def test_other_plans_are_their_own_conditions(root):
    sources = ["halfcheetah", "walker2d"]
    write_run(root, "full/hopper/s0", "transfer", ["hopper"], 0, SHAPE, source_tasks=sources, plan="full")
    write_run(root, "dyn/hopper/s0", "transfer", ["hopper"], 0, SHAPE, omega=0.2, source_tasks=sources,
              plan="dynamics", omega_dynamics=0.5)
    evals = A.load_evals(root)
    groups = set(A.learning_curves(evals)["group"])
    assert {"transfer full (2 tasks)", "transfer dynamics ω=0.2 ω_dyn=0.5 (2 tasks)"} <= groups
    assert A.paper_table(evals, omega=0.2).loc["hopper", "2 Tasks"] == "118 ± 10"  # plan 'paper' only
    assert A.paper_table(evals, omega=0.2, plan="dynamics").loc["hopper", "2 Tasks"] == "8"  # one seed: no std


def test_omega_table(evals):
    table = A.omega_table(evals, "hopper")
    assert list(table.index) == ["0.0", "0.2", "Baseline"] and list(table.columns) == ["2 Tasks"]
    assert table.loc["0.0", "2 Tasks"] == "68 ± 10"
    assert table.loc["0.2", "2 Tasks"] == "118 ± 10"
    assert table.loc["Baseline", "2 Tasks"] == "18 ± 10"
    with pytest.raises(ValueError, match="target"):
        A.omega_table(evals, "ant")


# ---------------------------------------------------------------- the paper's numbers


def test_paper_reference_spot_checks():
    def ref(table, target, column, omega=None):
        rows = A.paper_reference(table)
        rows = rows[(rows["target"] == target) & (rows["column"] == column)]
        if omega is not None:
            rows = rows[np.isclose(rows["omega"], omega)]
        (row,) = rows.itertuples()
        return row.mean, row.std

    assert ref("overall_omega0.2", "hopper", "3 Tasks") == (5538, 4720)
    assert ref("final_omega0.0", "walker2d", "3 Tasks") == (1368, 613)
    assert ref("final_omega0.0", "invertedpendulum", "Baseline") == (883, 17)
    assert ref("overall_omega0.0", "invertedpendulum", "2 Tasks") == (847, 135)
    assert ref("sweep_hopper", "hopper", "3 Tasks", omega=0.1) == (6542, 4469)
    assert ref("sweep_inverteddoublependulum", "inverteddoublependulum", "Baseline") == (1194, 306)
    counts = A.paper_reference().groupby("table").size()
    assert counts.to_dict() == {t: 24 if "omega" in t else 19 for t in A.PAPER_TABLES}
    with pytest.raises(ValueError, match="table"):
        A.paper_reference("table1")


def test_paper_reference_is_self_consistent():
    """The sweep rows for omega 0.2 and 0.0 repeat the main tables; baselines agree everywhere."""
    ref = A.paper_reference()
    for table in ("sweep_halfcheetah", "sweep_hopper", "sweep_inverteddoublependulum"):
        target = table.removeprefix("sweep_")
        sweep = ref[ref["table"] == table]
        for omega in ("0.2", "0.0"):
            main = ref[(ref["table"] == f"overall_omega{omega}") & (ref["target"] == target)]
            rows = sweep[np.isclose(sweep["omega"].fillna(-1), float(omega)) | sweep["omega"].isna()]
            pair = rows.merge(main, on=["column"])
            assert len(pair) == 4 and (pair["mean_x"] == pair["mean_y"]).all() and (pair["std_x"] == pair["std_y"]).all()


def test_format_table_of_paper_reference():
    table = A.format_table(A.paper_reference("overall_omega0.2"))
    assert list(table.index) == list(A.PAPER_TARGETS)
    assert table.loc["hopper", "3 Tasks"] == "5538 ± 4720"
    sweep = A.format_table(A.paper_reference("sweep_halfcheetah"), rows="omega")
    assert list(sweep.index) == ["0.0", "0.1", "0.2", "0.3", "0.4", "0.5", "Baseline"]
    assert sweep.loc["0.4", "4 Tasks"] == "2162 ± 789"


def test_comparison_table(evals):
    comp = A.comparison_table(A.paper_table_numeric(evals, omega=0.2), "overall_omega0.2")
    row = cell(comp, target="hopper", column="2 Tasks")
    assert (row["ours_mean"], row["ours_std"], row["paper_mean"], row["paper_std"]) == (118, 10, 1911, 712)
    assert "budgets differ" in row["note"] and "source tasks" not in row["note"]
    idp = comp[comp["target"] == "inverteddoublependulum"]
    assert len(idp) == 4 and idp["note"].str.contains("not comparable").all()
    assert "no runs" in cell(comp, target="ant", column="Baseline")["note"]
    assert list(comp["target"].drop_duplicates()) == list(A.PAPER_TARGETS)
    with pytest.raises(ValueError, match="metric"):
        A.comparison_table(A.paper_table_numeric(evals, omega=0.2), "final_omega0.2")
    with pytest.raises(ValueError, match="omega"):
        A.comparison_table(A.paper_table_numeric(evals, omega=0.0), "overall_omega0.2")
    sweep = A.comparison_table(A.omega_table_numeric(evals, "hopper"), "sweep_hopper")
    assert cell(sweep, column="2 Tasks", omega=0.0)["ours_mean"] == 68
    assert len(sweep) == 19


# ---------------------------------------------------------------- curves and intervals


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
    assert A.interval([[1.0, 1.0], [3.0, 3.0]], _pooled_iqm, n_boot=200) == (2.0, 2.0)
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
    assert (t["jumpstart"], t["auc"], t["final"], t["n_seeds"]) == (100, 115, 130, 3)
    for metric in ("jumpstart", "auc", "final", "transfer_ratio"):
        assert t[f"{metric}_low"] <= t[metric] <= t[f"{metric}_high"]
    # AUC over [10k, 50k]: baseline seeds 5, 15, 25 (x 40k), transfer + 100 each: (115 / 15)
    assert t["transfer_ratio"] == pytest.approx(115 / 15)
    assert (t["poi_baseline"], t["poi_omega0"]) == (1.0, 1.0)  # every transfer run ends above every other
    # threshold: the baseline's mean final, 30; transfer seeds reach it at their first evaluation
    assert (t["threshold"], t["time_to_threshold"], t["never_reached"]) == (30, 10_000, 0)
    assert t["negative_transfer"] == ""
    omega0 = table[table["label"] == "transfer ω=0.0 (2 tasks)"].iloc[0]
    assert math.isnan(omega0["poi_omega0"]) and omega0["poi_baseline"] == 1.0
    base = table[table["label"] == "baseline"].iloc[0]
    assert math.isnan(base["transfer_ratio"]) and math.isnan(base["poi_baseline"])
    assert (base["time_to_threshold"], base["never_reached"]) == (50_000, 0)  # each seed's last evaluation
    strict = A.transfer_metrics_table(evals[evals["target"] == "hopper"], window=WINDOW, thresholds={"hopper": 155},
                                      n_boot=100)
    s = strict[strict["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    assert (s["time_to_threshold"], s["never_reached"]) == (50_000, 2)  # only seed 2 reaches 155 (at 50k: 160)
    with pytest.raises(ValueError, match="statistic"):
        A.transfer_metrics_table(evals, statistic="median")


def test_negative_transfer_is_flagged(root):
    for seed in range(3):  # a transfer far below the baseline at every evaluation
        write_run(root, f"transfer/w0.5/hopper/s{seed}", "transfer", ["hopper"], seed, [-100 + seed] * 5, omega=0.5,
                  source_tasks=["halfcheetah", "walker2d"])
    table = A.transfer_metrics_table(A.load_evals(root), window=WINDOW, n_boot=500)
    row = table[table["label"] == "transfer ω=0.5 (2 tasks)"].iloc[0]
    assert row["negative_transfer"] == "jumpstart, auc, final, transfer_ratio, poi_baseline"
    assert row["never_reached"] == 3 and math.isnan(row["time_to_threshold"]) and row["poi_omega0"] == 0.0
    good = table[table["label"] == "transfer ω=0.2 (2 tasks)"].iloc[0]
    assert good["negative_transfer"] == ""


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
    table = pd.DataFrame({"label": ["a", "b"], "m": [1.25, math.nan], "m_low": [1.0, math.nan],
                          "m_high": [2.0, math.nan]})
    assert A.format_intervals(table, ["m"], keep=["label"])["m"].tolist() == ["1.2 [1.0, 2.0]", ""]
    note = A.scale_note(A.load_runs(evals["run"].iloc[0].rsplit("/baseline", 1)[0]))
    assert note.startswith("Profile test: target runs of 50,000 environment steps (the paper: 1,000,000), 3 seeds")
    assert "not the paper's scale" in note


def test_analysis_does_not_import_torch():
    code = "import sys, ftlkit.analysis; print(sorted({'torch', 'pybullet'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ---------------------------------------------------------------- the study report


def test_learning_curves_align_evaluations_to_their_boundary(tmp_path):
    """Seeds evaluate a few steps past each eval_every boundary: they are averaged per boundary."""
    for seed, late in enumerate([130, 470]):
        folder = write_run(tmp_path, f"s{seed}", "baseline", ["hopper"], seed, [10 * seed] * 5)
        params = yaml.safe_load((folder / "params.yaml").read_text())
        (folder / "params.yaml").write_text(yaml.safe_dump({**params, "eval_every": 10_000}))
        ev = pd.read_csv(folder / "eval.csv")
        ev.assign(step=ev["step"] + late).to_csv(folder / "eval.csv", index=False)
    curves = A.learning_curves(A.load_evals(tmp_path))
    assert curves["step"].tolist() == STEPS
    assert curves["n_seeds"].tolist() == [2] * 5 and curves["mean"].tolist() == [5] * 5


def test_report_tables(evals):
    tables = A.report_tables(evals, omega=0.2, window=WINDOW, n_boot=200)
    assert list(tables) == [
        "overall_omega0.2", "final_omega0.2", "overall_omega0.0", "final_omega0.0",
        "sweep_hopper_overall", "sweep_hopper_final", "transfer_metrics", "aggregate_metrics", "performance_profile",
        "paper_overall_omega0.2", "paper_final_omega0.2", "paper_overall_omega0.0", "paper_final_omega0.0",
        "paper_sweep_hopper",
    ]
    assert cell(tables["overall_omega0.2"], target="hopper", column="2 Tasks")["mean"] == 118
    assert cell(tables["final_omega0.0"], target="hopper", column="2 Tasks")["mean"] == 80
    assert cell(tables["sweep_hopper_overall"], omega=0.0, column="2 Tasks")["mean"] == 68
    paper = tables["paper_overall_omega0.2"]
    assert set(paper["target"]) == {"hopper", "halfcheetah"}  # our targets only
    row = cell(paper, target="hopper", column="2 Tasks")
    assert (row["ours_mean"], row["paper_mean"]) == (118, 1911)
    assert set(tables["paper_sweep_hopper"]["omega"].dropna()) == {0.0, 0.1, 0.2, 0.3, 0.4, 0.5}
    assert list(A.report_tables(evals[evals["kind"] != "transfer"])) == []
    with pytest.raises(ValueError, match="statistic"):
        A.report_tables(evals, statistic="median")


def test_plot_omega_sweep(evals):
    fig = A.plot_omega_sweep(A.omega_table_numeric(evals, "hopper"))
    try:
        labels = [text.get_text() for text in fig.axes[0].get_legend().get_texts()]
        assert sorted(labels) == ["2 Tasks", "Baseline"]
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="one target"):
        A.plot_omega_sweep(A.paper_table_numeric(evals, 0.2))


def test_style_table():
    table = pd.DataFrame({"omega": [0.0, math.nan], "n_seeds": [3.0, math.nan], "mean": [1.25, 2.0], "note": ["a", ""]})
    html = A.style_table(table, decimals=1).to_html()
    cells = [td.split(">", 1)[1] for td in html.split("<td ")[1:]]
    assert [c.split("<", 1)[0] for c in cells] == ["0.0", "3", "1.2", "a", "", "", "2.0", ""]


def test_plot_policy_evaluation_one_panel_per_task_and_named_columns():
    curves = pd.DataFrame({"run": ["a", "a", "b", "b"], "task": ["hopper"] * 4, "step": [10, 20, 10, 20],
                           "return": [1.0, 2.0, 1.5, 2.5]})
    final = pd.DataFrame({"run": ["a", "a", "b", "b", "a", "a"], "task": ["hopper"] * 6,
                          "policy": ["dreamer"] * 4 + ["random"] * 2, "return": [3.0, 4.0, 2.0, 2.2, 0.0, 1.0]})
    fig = A.plot_policy_evaluation(curves, final)
    (ax,) = fig.axes
    assert ax.get_title() == "Hopper"
    labels = {text.get_text() for text in ax.get_legend().get_texts()}
    assert labels == {"a (evaluations)", "b (evaluations)", "final policy (2 episodes, ±1 std)",
                      "random policy (0 ± 1)"}
    with pytest.raises(ValueError, match="policy"):
        A.plot_policy_evaluation(curves, final.drop(columns="policy"))


def test_final_window_counts_evaluations_at_their_boundaries():
    """A seed whose evaluations came late past their boundaries gets as many in its window as the others."""
    def run(name, steps):
        meta = {c: math.nan for c in A.RUN_COLUMNS}
        meta.update(run=name, kind="baseline", target="hopper", tasks="hopper", eval_every=10_000, seed=0,
                    steps=30_000, profile="cpu")
        return pd.DataFrame([{**meta, "task": "hopper", "step": s, "return": float(s)} for s in steps])

    evals = pd.concat([run("late", [0, 10_500, 20_010, 30_400]), run("exact", [0, 10_000, 20_000, 30_000])])
    final = A.final_performance(evals, window=20_000).set_index("run")["final"]
    assert final["late"] == (20_010 + 30_400) / 2   # boundaries 20k and 30k, not 10.5k as well
    assert final["exact"] == (20_000 + 30_000) / 2


def test_doubtful_paper_stds_are_the_final_cells_that_repeat_the_overall_std():
    ref = A.paper_reference()
    doubtful = ref[ref["std_doubt"] != ""]
    assert len(doubtful[doubtful["sources"] == "2"]) == 7
    for _, row in doubtful.iterrows():
        twin = ref[(ref["table"] == row["table"].replace("final_", "overall_")) & (ref["target"] == row["target"])
                   & (ref["sources"] == row["sources"])]
        assert row["table"].startswith("final_") and twin["std"].item() == row["std"]
    assert ref.loc[(ref["table"] == "final_omega0.0") & (ref["target"] == "invertedpendulum")
                   & (ref["sources"] == "2"), "std_doubt"].item() == "repeats the overall table's std"
