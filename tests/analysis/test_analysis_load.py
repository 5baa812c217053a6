"""Loading run folders and evaluations (ftlkit.analysis), on hand-made run folders."""

import math
import subprocess
import sys

import pytest

from ftlkit import analysis as A

from analysis_runs import SHAPE, evals, root, write_run  # noqa: F401 (fixtures)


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


def test_analysis_does_not_import_torch():
    code = "import sys, ftlkit.analysis; print(sorted({'torch', 'pybullet'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
