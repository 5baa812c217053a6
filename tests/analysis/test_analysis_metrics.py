"""Per-run metrics: overall, final, jumpstart, area under the curve, time to threshold (ftlkit.analysis), on
hand-made run folders."""

import math

import pytest

from ftlkit import analysis as A

from analysis_runs import WINDOW, evals, root  # noqa: F401 (fixtures)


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
    assert auc[(auc["kind"] == "transfer") & (auc["omega"] == 0.2)].sort_values("seed")["auc"].tolist() == [
        105,
        115,
        125,
    ]

    ttt = A.time_to_threshold(hopper, threshold=50)
    base_ttt = ttt[ttt["kind"] == "baseline"].sort_values("seed")["time_to_threshold"].tolist()
    assert math.isnan(base_ttt[0]) and base_ttt[1:] == [50_000, 50_000]
    t02_ttt = ttt[(ttt["kind"] == "transfer") & (ttt["omega"] == 0.2)].sort_values("seed")["time_to_threshold"]
    assert t02_ttt.tolist() == [10_000, 10_000, 10_000]
    with pytest.raises(ValueError, match="first_k"):
        A.jumpstart(hopper, first_k=0)
