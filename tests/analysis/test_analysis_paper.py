"""The paper's reported numbers and the comparison against them (ftlkit.analysis), on hand-made run folders."""

import numpy as np
import pytest

from ftlkit import analysis as A

from analysis_runs import cell, evals, root  # noqa: F401 (fixtures)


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
            assert (
                len(pair) == 4 and (pair["mean_x"] == pair["mean_y"]).all() and (pair["std_x"] == pair["std_y"]).all()
            )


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


def test_paper_sweep_is_table_3_where_the_paper_swept_the_target_else_its_two_omegas():
    sweep = A.paper_sweep("halfcheetah", "overall")
    assert set(sweep["table"]) == {"sweep_halfcheetah"} and len(sweep) == 19
    # Table 3 reports overall performance only: the final sweep has the main tables' omegas 0.0 and 0.2,
    # 3 source sets each, and the baseline once (Table 2's final: 2614 and 2820 from 2 tasks, baseline 2264)
    final = A.paper_sweep("halfcheetah", "final")
    assert set(final["table"]) == {"final_omega0.0", "final_omega0.2"} and len(final) == 7
    two = final[final["column"] == "2 Tasks"].sort_values("omega")
    assert two["mean"].tolist() == [2614, 2820]
    assert final.loc[final["column"] == "Baseline", "mean"].tolist() == [2264]
    pendulum = A.paper_sweep("invertedpendulum", "overall")  # no Table 3 sweep of this target
    assert set(pendulum["table"]) == {"overall_omega0.0", "overall_omega0.2"} and len(pendulum) == 7
    assert A.paper_sweep("pong", "overall") is None
