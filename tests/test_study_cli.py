"""The study as the terminal shows it: --set for one invocation, the bar's run-hours, the report's path, no lock
left."""

import pytest

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.study.execute import Progress
from ftlkit.training.run_files import RunStatus

from conftest import tiny_notebook


def test_set_overrides_grid_keys_for_one_invocation_and_the_plan_says_so(capsys):
    assert main(["study", "--profile", "smoke", "--dry-run", "--set", "seeds=[0]", "--set", "target_steps=2e4"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("grid smoke with --set seeds=[0], target_steps='2e4' (this invocation only)")
    assert "baseline_walker2d_s0  20,000 env steps" in out and "baseline_walker2d_s1" not in out
    assert main(["study", "--profile", "smoke", "--dry-run"]) == 0  # the grid file is unchanged
    assert "baseline_walker2d_s1  600 env steps" in capsys.readouterr().out


def test_set_replaces_source_seed_by_source_seeds(capsys):
    grid = study.grid_with(study.GRID, "smoke", {"source_seeds": [0, 1]})
    assert study.load_grid(grid, "smoke")["source_seeds"] == [0, 1]


@pytest.mark.parametrize(
    "item, message",
    [
        ("bogus=1", "--set: unknown grid key\\(s\\) bogus; allowed: targets"),
        ("seeds=[-1]", "seeds must be a non-empty list of integers >= 0"),
        ("seeds", "--set: expected key=value"),
    ],
)
def test_a_bad_set_is_one_line(item, message, capsys):
    assert main(["study", "--profile", "smoke", "--dry-run", "--set", item]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1
    assert __import__("re").search(message, err)


def test_the_bar_counts_run_hours_done_and_left(tmp_path):
    runs = study.expand(study.GRID, "smoke")
    progress = Progress(runs, tmp_path, 0)
    progress.hours = study.run_hours(runs)
    assert progress.hours["source_halfcheetah+hopper_s0"] == pytest.approx(
        600 / 1e6 * study.HOURS_PER_1E6_STEPS["smoke"]
    )
    total = sum(progress.hours.values())
    assert progress.hours_done_and_left() == {"run-hours": f"0.0 done, {total:.1f} left"}
    progress.finish(runs[0], RunStatus.DONE)
    assert progress.hours_done_and_left() == {
        "run-hours": f"{progress.hours[runs[0].name]:.1f} done, {total - progress.hours[runs[0].name]:.1f} left"
    }
    progress.bar.close()


@pytest.mark.slow
def test_a_finished_study_leaves_no_lock_file(tmp_path):
    notebook = tiny_notebook(
        tmp_path / "tiny.ipynb", 'out: str = "."', 'from pathlib import Path\nPath(out, "done").touch()'
    )
    runs = [
        study.RunSpec(name, "source", (), None, None, 0, 1, (), str(notebook), {"out": name}, name)
        for name in ("a", "b")
    ]
    root = tmp_path / "study"
    assert study.run_study(runs, root) == {"a": "done", "b": "done"}
    assert not list(root.rglob("*.lock"))


def test_the_grid_table_of_docs_studies_md_is_the_grids():
    from ftlkit.study import gridtable

    assert gridtable.DOC.read_text() == gridtable.with_table(gridtable.DOC.read_text()), (
        "regenerate it: python -m ftlkit.study.gridtable"
    )
    assert gridtable.row(study.GRID, "paper").endswith("| 2e6 / 1e6 | 16, 18, 324 |")
