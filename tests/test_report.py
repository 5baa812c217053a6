"""The rendered study report over real smoke runs: videos linked, captions, scale, no prompts, no machine paths,
re-renders."""

import re
import shutil

import papermill
import pytest

from ftlkit import study
from ftlkit.study import papermill_engine
from ftlkit.training.experiment import train_run, transfer_run

from conftest import FAST


@pytest.fixture(scope="module")
def smoke_study(smoke_source, tmp_path_factory):
    """A study folder: the smoke source, a walker2d baseline and a transfer at omega 0.2 from the source."""
    root = tmp_path_factory.mktemp("study")
    overrides = {**FAST, "steps": 400}
    train_run(root / "baseline", "smoke", ["walker2d"], seed=0, overrides=overrides, progress=False)
    transfer_run(root / "transfer", smoke_source, "walker2d", 0.2, profile="smoke", overrides=overrides, progress=False)
    shutil.copytree(smoke_source, root / "source")
    return root


def render(root, name):
    executed = root / f"{name}.ipynb"
    papermill.execute_notebook(
        str(study.REPO / "notebooks" / "04_report.ipynb"),
        str(executed),
        parameters={"root": str(root), "final_window": 200, "n_boot": 200},
        kernel_name=study.KERNEL,
        engine_name=papermill_engine.ENGINE,
        progress_bar=False,
        cwd=str(root),
    )  # as a study runs it: the videos link from its folder
    tables = {p.name: p.read_bytes() for p in sorted((root / "tables").iterdir())}
    return study.render_html(executed).read_text(), tables


@pytest.mark.slow
def test_the_smoke_report_links_videos_and_re_renders_the_same_tables(smoke_study):
    html, tables = render(smoke_study, "report")
    # the baseline's and the transfer's final episodes and open loops at the end, the transfer's open loop at
    # step 0, and the source's final episode and open loop on each of its two tasks, linked relative to the report
    gifs = re.findall(r'<img [^>]*src="([^"]+\.gif)"', html)
    assert len(gifs) == 2 + 2 + 1 + 4 and all((smoke_study / gif).is_file() for gif in gifs)
    assert "open loop at step 0" in html and "open loop at the end" in html
    assert f"Run folders found below <code>{smoke_study.name}</code>" in html
    assert str(smoke_study) not in html  # the machine's paths: never in the page
    assert re.search("This is not the paper(&#x27;|')s scale", html)
    assert "Profile smoke: target runs of 400 environment steps" in html
    assert not re.search(r"In(&nbsp;|\s)\[\d*\]|Out\[\d+\]", html)  # no input or output prompts
    assert html.count("<em>") >= 10  # a caption under every table and figure
    assert {"transfer_metrics.csv", "aggregate_metrics.csv", "performance_profile.csv", "sources.csv"} <= set(tables)
    assert "How each source run did on each of its tasks" in html
    figures = {p.name for p in (smoke_study / "figures").iterdir()}
    assert {
        "sweep_walker2d_overall.png",
        "sweep_walker2d_final.png",
        "performance_profile.png",
        "source_curves.png",
    } <= figures
    header = tables["transfer_metrics.csv"].decode().splitlines()[0].split(",")
    assert {
        "transfer_gain",
        "time_to_threshold",
        "time_to_threshold_median",
        "reached",
        "interval",
        "negative_transfer",
    } <= set(header)
    assert "comparisons.csv" in tables and "the exact sign-flip test" in html and "tables/comparisons.csv" in html
    _, again = render(smoke_study, "again")
    assert again == tables  # seeded intervals, ordered rows: byte-identical
