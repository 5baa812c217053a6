"""The published summaries of the learning check and of the plateau factorial are today's: what today's
summary code writes from their published runs (run `python -m ftlkit evidence summary` or
`python -m ftlkit plateau summary --stage S` when this fails)."""

import pandas as pd
import pytest

from ftlkit.investigations import evidence, plateau
from ftlkit.paths import REPO

from conftest import assert_same_picture

STAGES = sorted(stage for stage in plateau.STAGES if (REPO / plateau.RESULTS / stage).is_dir())


def assert_same_files(today, published, names):
    for name in names:
        if name.endswith(".png"):
            assert_same_picture(today / name, published / name, name)
        else:
            pd.testing.assert_frame_equal(pd.read_csv(today / name), pd.read_csv(published / name), rtol=1e-9, obj=name)


def test_the_learning_checks_verdict_and_figure_are_todays(tmp_path):
    evidence.write_summary(REPO / evidence.RESULTS, tmp_path)
    assert_same_files(tmp_path, REPO / evidence.RESULTS, [evidence.VERDICT_FILE, evidence.TRAINING_FIGURE])


@pytest.mark.parametrize("stage", STAGES)
def test_a_plateau_stages_tables_and_figure_are_todays(stage, tmp_path):
    plateau.write_summary(stage, REPO / plateau.RESULTS, REPO / evidence.RESULTS, tmp_path)
    assert_same_files(tmp_path, REPO / plateau.RESULTS / stage, plateau.SUMMARY_FILES)
