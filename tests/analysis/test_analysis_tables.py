"""The paper's tables from run folders (ftlkit.analysis), on hand-made run folders."""

import math

import pytest

from ftlkit import analysis as A
from ftlkit import paper

from analysis_runs import BUDGET, SHAPE, WINDOW, cell, evals, root, write_run  # noqa: F401 (fixtures)


def paper_table(evals, omega, metric="overall", window=paper.FINAL_WINDOW, std="std", plan="paper"):
    """The paper's omega table as the report shows it: targets x sources, 'mean ± std'."""
    return A.format_table(A.paper_table_numeric(evals, omega, metric, window, plan), "target", std)


def omega_table(evals, target):
    """An omega-sweep table as 03_omega_ablation shows it: omegas x sources plus a Baseline row."""
    return A.format_table(A.omega_table_numeric(evals, target), "omega")


def test_paper_table_numeric_and_strings(evals):
    numeric = A.paper_table_numeric(evals, omega=0.2)
    t = cell(numeric, target="hopper", column="2 Tasks")
    assert (t["mean"], t["std"], t["n_seeds"], t["steps"]) == (118, 10, 3, BUDGET)
    b = cell(numeric, target="hopper", column="Baseline")
    assert (b["mean"], b["std"]) == (18, 10)
    # the authors' pooled std: over all 15 returns of the 3 baseline seeds (ddof=0)
    assert b["pooled_std"] == pytest.approx(math.sqrt(4840 / 15))
    assert b["pooled_std"] != pytest.approx(b["std"])

    table = paper_table(evals, omega=0.2)
    assert list(table.index) == ["halfcheetah", "hopper"] and list(table.columns) == ["2 Tasks", "Baseline"]
    assert table.loc["hopper", "2 Tasks"] == "118 ± 10"
    assert table.loc["hopper", "Baseline"] == "18 ± 10"
    assert table.loc["halfcheetah", "Baseline"] == "10 ± 7"  # std of 5, 15 with ddof=1 = 7.07
    assert table.loc["halfcheetah", "2 Tasks"] == ""
    pooled = paper_table(evals, omega=0.2, std="pooled_std")
    assert pooled.loc["hopper", "Baseline"] == "18 ± 18"
    assert pooled.loc["halfcheetah", "Baseline"] == "10 ± 5"


def test_final_table_and_omega_zero(evals):
    final = paper_table(evals, omega=0.2, metric="final", window=WINDOW)
    assert final.loc["hopper", "2 Tasks"] == "130 ± 10" and final.loc["hopper", "Baseline"] == "30 ± 10"
    zero = paper_table(evals, omega=0.0)
    assert zero.loc["hopper", "2 Tasks"] == "68 ± 10"
    with pytest.raises(ValueError, match="metric"):
        paper_table(evals, omega=0.2, metric="best")
    with pytest.raises(ValueError, match="omega"):
        paper_table(evals, omega=2.0)


def test_incomplete_runs_only_when_asked(root):
    everything = A.load_evals(root, complete_only=False)
    t = cell(A.paper_table_numeric(everything, omega=0.2), target="hopper", column="2 Tasks")
    assert t["n_seeds"] == 4 and t["mean"] == (108 + 118 + 128 + 1000) / 4


def test_pooled_std_function(evals):
    pooled = A.pooled_std(evals[evals["target"] == "hopper"])
    base = pooled[pooled["kind"] == "baseline"]["pooled_std"].item()
    assert base == pytest.approx(math.sqrt(4840 / 15))


def test_two_conditions_in_one_cell_are_refused(root):
    write_run(
        root, "transfer/other/hopper/s0", "transfer", ["hopper"], 0, SHAPE, omega=0.2, source_tasks=["ant", "walker2d"]
    )
    with pytest.raises(ValueError, match="several conditions"):
        paper_table(A.load_evals(root), omega=0.2)


def test_other_plans_are_their_own_conditions(root):
    sources = ["halfcheetah", "walker2d"]
    write_run(root, "full/hopper/s0", "transfer", ["hopper"], 0, SHAPE, source_tasks=sources, plan="full")
    write_run(
        root,
        "dyn/hopper/s0",
        "transfer",
        ["hopper"],
        0,
        SHAPE,
        omega=0.2,
        source_tasks=sources,
        plan="dynamics",
        omega_dynamics=0.5,
    )
    evals = A.load_evals(root)
    groups = set(A.learning_curves(evals)["group"])
    assert {"transfer full (2 tasks)", "transfer dynamics ω=0.2 ω_dyn=0.5 (2 tasks)"} <= groups
    assert paper_table(evals, omega=0.2).loc["hopper", "2 Tasks"] == "118 ± 10"  # plan 'paper' only
    assert paper_table(evals, omega=0.2, plan="dynamics").loc["hopper", "2 Tasks"] == "8"  # one seed: no std


def test_omega_table(evals):
    table = omega_table(evals, "hopper")
    assert list(table.index) == ["0.0", "0.2", "Baseline"] and list(table.columns) == ["2 Tasks"]
    assert table.loc["0.0", "2 Tasks"] == "68 ± 10"
    assert table.loc["0.2", "2 Tasks"] == "118 ± 10"
    assert table.loc["Baseline", "2 Tasks"] == "18 ± 10"
    with pytest.raises(ValueError, match="target"):
        omega_table(evals, "ant")
