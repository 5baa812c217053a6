"""The study report's tables and plots (ftlkit.analysis), on hand-made run folders."""

import math
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import pytest
import yaml

from ftlkit import analysis as A

from analysis_runs import STEPS, WINDOW, cell, evals, root, write_run  # noqa: F401 (fixtures)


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
        "overall_omega0.2",
        "final_omega0.2",
        "overall_omega0.0",
        "final_omega0.0",
        "sweep_hopper_overall",
        "sweep_hopper_final",
        "transfer_metrics",
        "comparisons",
        "aggregate_metrics",
        "performance_profile",
        "sources",
        "paper_overall_omega0.2",
        "paper_final_omega0.2",
        "paper_overall_omega0.0",
        "paper_final_omega0.0",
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
    assert list(A.report_tables(evals[evals["kind"] != "transfer"])) == ["sources"]  # a study whose transfers wait
    assert list(A.report_tables(evals[evals["kind"] == "baseline"])) == []
    sources = tables["sources"]  # the source's returns 1 to 5 on both tasks; the final window: the last two
    assert sources.columns.tolist() == A.SOURCE_COLUMNS
    assert sources[["run", "tasks", "task"]].values.tolist() == [
        ["source", "halfcheetah+walker2d", "halfcheetah"],
        ["source", "halfcheetah+walker2d", "walker2d"],
    ]
    assert sources[["first", "final", "best"]].values.tolist() == [[1, 4.5, 5], [1, 4.5, 5]]
    assert A.source_table(evals[evals["kind"] != "source"]).empty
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


def test_the_sweep_beside_the_papers_table_3(evals):
    fig = A.plot_omega_sweep(A.omega_table_numeric(evals, "hopper"), paper=A.paper_reference("sweep_hopper"))
    try:
        ours, theirs = fig.axes
        assert "Table 3" in theirs.get_title() and "ours" in ours.get_title()
        lines = {text.get_text() for text in theirs.get_legend().get_texts()}
        assert lines == {"2 Tasks", "Baseline"}  # the paper's columns that we have runs for, no more
        (bars,) = [c for c in theirs.containers]  # the 2-task sweep: the paper's 6 omegas and their means
        assert list(bars.lines[0].get_ydata()) == [1917, 2041, 1911, 2670, 2076, 1975]
        assert theirs.lines[-1].get_ydata()[0] == 1340  # the paper's baseline
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="paper holds no row of target 'hopper'"):
        A.plot_omega_sweep(A.omega_table_numeric(evals, "hopper"), paper=A.paper_reference("sweep_halfcheetah"))


def test_style_table():
    table = pd.DataFrame(
        {
            "omega": [0.0, math.nan],
            "n_seeds": [3.0, math.nan],
            "mean": [1.25, -0.04],
            "p_holm": [0.0625, 0.5],
            "note": ["a", ""],
        }
    )
    html = A.style_table(table, decimals=1).to_html()
    cells = [td.split(">", 1)[1] for td in html.split("<td ")[1:]]
    assert [c.split("<", 1)[0] for c in cells] == ["0.0", "3", "1.2", "0.0625", "a", "", "", "0.0", "0.50", ""]


def test_no_number_is_printed_as_minus_zero():
    assert [A.format_number(v) for v in (-0.0, -0.4, -4.5e-14, -0.6, -1234.5)] == ["0", "0", "0", "-1", "-1,234"]
    assert A.format_number(-0.04, 1) == "0.0" and A.format_cell(-0.3, 12.0) == "0 ± 12"
    table = pd.DataFrame({"m": [-1e-13], "m_low": [-25.2], "m_high": [25.2]})
    assert A.format_intervals(table, ["m"], keep=())["m"].item() == "0.0 [-25.2, 25.2]"


def test_a_report_table_is_titled_by_what_it_shows(evals):
    tables = A.report_tables(evals, omega=0.2, window=WINDOW, n_boot=100)
    titles = {name: A.table_title(name) for name in tables}
    assert titles["final_omega0.2"] == "Final return at ω = 0.2"
    assert titles["sweep_hopper_overall"] == "Hopper: overall return against ω"
    assert titles["paper_overall_omega0.0"] == "The paper beside ours: overall return at ω = 0.0"
    assert titles["paper_sweep_hopper"] == "The paper beside ours: Hopper, overall return against ω (Table 3)"
    assert not any("_" in title for title in titles.values())  # no table's raw name as its title
    with pytest.raises(ValueError, match="not one of the report's"):
        A.table_title("nonsense")


def test_plot_policy_evaluation_one_panel_per_task_and_named_columns():
    curves = pd.DataFrame(
        {"run": ["a", "a", "b", "b"], "task": ["hopper"] * 4, "step": [10, 20, 10, 20], "return": [1.0, 2.0, 1.5, 2.5]}
    )
    final = pd.DataFrame(
        {
            "run": ["a", "a", "b", "b", "a", "a"],
            "task": ["hopper"] * 6,
            "policy": ["dreamer"] * 4 + ["random"] * 2,
            "return": [3.0, 4.0, 2.0, 2.2, 0.0, 1.0],
        }
    )
    fig = A.plot_policy_evaluation(curves, final)
    (ax,) = fig.axes
    assert ax.get_title() == "Hopper"
    labels = {text.get_text() for text in ax.get_legend().get_texts()}
    assert labels == {
        "a (evaluations)",
        "b (evaluations)",
        "final policy (2 episodes, ±1 std)",
        "random policy (0 ± 1)",
    }
    with pytest.raises(ValueError, match="policy"):
        A.plot_policy_evaluation(curves, final.drop(columns="policy"))


def test_final_window_counts_evaluations_at_their_boundaries():
    """A seed whose evaluations came late past their boundaries gets as many in its window as the others."""

    def run(name, steps):
        meta = {c: math.nan for c in A.RUN_COLUMNS}
        meta.update(
            run=name,
            kind="baseline",
            target="hopper",
            tasks="hopper",
            eval_every=10_000,
            seed=0,
            steps=30_000,
            profile="cpu",
        )
        return pd.DataFrame([{**meta, "task": "hopper", "step": s, "return": float(s)} for s in steps])

    evals = pd.concat([run("late", [0, 10_500, 20_010, 30_400]), run("exact", [0, 10_000, 20_000, 30_000])])
    final = A.final_performance(evals, window=20_000).set_index("run")["final"]
    assert final["late"] == (20_010 + 30_400) / 2  # boundaries 20k and 30k, not 10.5k as well
    assert final["exact"] == (20_000 + 30_000) / 2


def test_doubtful_paper_stds_are_the_final_cells_that_repeat_the_overall_std():
    ref = A.paper_reference()
    doubtful = ref[ref["std_doubt"] != ""]
    assert len(doubtful[doubtful["sources"] == "2"]) == 7
    for _, row in doubtful.iterrows():
        twin = ref[
            (ref["table"] == row["table"].replace("final_", "overall_"))
            & (ref["target"] == row["target"])
            & (ref["sources"] == row["sources"])
        ]
        assert row["table"].startswith("final_") and twin["std"].item() == row["std"]
    assert (
        ref.loc[
            (ref["table"] == "final_omega0.0") & (ref["target"] == "invertedpendulum") & (ref["sources"] == "2"),
            "std_doubt",
        ].item()
        == "repeats the overall table's std"
    )


def test_plot_source_curves_one_panel_per_source_task(evals):
    fig = A.plot_source_curves(evals)
    assert [ax.get_title() for ax in fig.axes] == ["HalfCheetah", "Walker2D"]
    assert [len(ax.lines) for ax in fig.axes] == [1, 1]
    assert fig.axes[0].lines[0].get_ydata().tolist() == [1, 2, 3, 4, 5]
    source = evals.loc[evals["kind"] == "source", "run"].iloc[0]
    assert "/" in source and fig.axes[0].lines[0].get_label() == Path(source).name  # never the machine's path
    plt.close(fig)
    with pytest.raises(ValueError, match="no source runs"):
        A.plot_source_curves(evals[evals["kind"] != "source"])
