"""A published report is today's: its tables and figures are what today's analysis makes of its published runs."""

import ast
import functools
import io
import json

import matplotlib.pyplot as plt
import pandas as pd
import papermill
import pytest

from ftlkit import analysis
from ftlkit.paths import REPO

from conftest import assert_same_picture

REPORTED = sorted(p.parent for p in (REPO / "results").glob("*/report.ipynb"))
# The study the README's Results lead with, its paired table in full.
README_STUDY = "cpu-walker2d"
# The report notebook's own defaults: a rendered report's metadata holds only the parameters it was given.
DEFAULTS = {
    name: ast.literal_eval(p["default"])
    for name, p in papermill.inspect_notebook(str(REPO / "notebooks" / "04_report.ipynb")).items()
}


@functools.cache
def todays_report(study):
    """The report's parameters (its defaults and those it was rendered with), its evals and today's tables."""
    given = json.loads((study / "report.ipynb").read_text())["metadata"]["papermill"]["parameters"]
    p = {**DEFAULTS, **given}
    evals = analysis.load_evals(study)
    return (
        p,
        evals,
        analysis.report_tables(evals, p["omega"], p["final_window"], p["statistic"], p["n_boot"], p["seed"]),
    )


@pytest.mark.parametrize("study", REPORTED, ids=[p.name for p in REPORTED])
def test_a_published_report_holds_the_tables_of_todays_analysis(study):
    """Rerender with `python -m ftlkit report --profile <study> --root results/<study>` when this fails."""
    _, _, tables = todays_report(study)
    published = {path.stem: path for path in (study / "tables").glob("*.csv")}
    assert sorted(published) == sorted(tables), "the report's tables are not today's set"
    for name, table in tables.items():
        expected = pd.read_csv(pd.io.common.StringIO(table.to_csv(index=False)))
        pd.testing.assert_frame_equal(pd.read_csv(published[name]), expected, rtol=1e-9, obj=name)


@pytest.mark.parametrize("study", REPORTED, ids=[p.name for p in REPORTED])
def test_a_published_report_holds_the_figures_of_todays_analysis(study):
    """Rerender as above when this fails (the figures are compared by their pixels: assert_same_picture)."""
    p, evals, tables = todays_report(study)
    figures = analysis.report_figures(evals, tables, p["omega"])
    published = {path.stem: path for path in (study / "figures").glob("*.png")}
    assert sorted(published) == sorted(figures), "the report's figures are not today's set"
    for name, figure in figures.items():
        rendered = io.BytesIO()
        figure.savefig(rendered, dpi=analysis.FIGURE_DPI)
        plt.close(figure)
        assert_same_picture(rendered, published[name], name)


@pytest.mark.parametrize("study", REPORTED, ids=[p.name for p in REPORTED])
def test_the_docs_state_the_published_finding(study):
    """Paste the output of `python -m ftlkit finding --root results/<study>` when this fails: both its tables into
    docs/findings.md, and the lead study's paired comparisons into README.md's Results too."""
    metrics, comparisons, _ = analysis.read_finding(study)
    paired = analysis.comparison_finding(comparisons)
    findings = (REPO / "docs" / "findings.md").read_text()
    assert paired in findings
    assert analysis.finding_table(metrics) in findings
    if study.name == README_STUDY:
        assert paired in (REPO / "README.md").read_text()
