"""The transfer gain on curves of any sign, and the power of the paired test (ftlkit.analysis), on constructed data."""

import math

import pandas as pd
import pytest

from ftlkit import analysis as A
from ftlkit.analysis import power as P

from analysis_runs import WINDOW, write_run


@pytest.mark.parametrize(
    "baseline, learning",
    [
        ([-100, -80, -60, -40, -20], 40),  # negative returns (halfcheetah's): AUC -60 from a first return of -100
        ([-20, -10, 0, 10, 20], 20),  # mixed: AUC 0, where a ratio of areas has no meaning at all
        ([0, 10, 20, 30, 40], 20),  # positive: AUC 20 from 0
    ],
)
@pytest.mark.parametrize("shift", [10, -10])  # a transfer better, or worse, by 10 at every evaluation
def test_the_transfer_gain_has_the_sign_of_the_transfer_whatever_the_sign_of_the_returns(
    tmp_path, baseline, learning, shift
):
    for seed in range(3):
        write_run(tmp_path, f"baseline_s{seed}", "baseline", ["hopper"], seed, [r + 5 * seed for r in baseline])
        write_run(
            tmp_path,
            f"transfer_s{seed}",
            "transfer",
            ["hopper"],
            seed,
            [r + 5 * seed + shift for r in baseline],
            omega=0.2,
            source_tasks=["walker2d"],
        )
    table = A.transfer_metrics_table(A.load_evals(tmp_path), window=WINDOW)
    gain = table.loc[table["kind"] == "transfer", "transfer_gain"].item()
    assert gain == pytest.approx(shift / learning)  # 10 / 40 = 0.25 on the negative curve, 0.5 on the others
    assert (gain > 0) == (shift > 0)
    assert "transfer_ratio" not in table.columns  # the transfer's AUC over the baseline's: inverted below 0


def test_a_baseline_that_does_not_learn_has_no_transfer_gain(tmp_path):
    for seed in range(2):
        write_run(tmp_path, f"baseline_s{seed}", "baseline", ["hopper"], seed, [-50] * 5)
        write_run(
            tmp_path, f"transfer_s{seed}", "transfer", ["hopper"], seed, [0] * 5, omega=0.2, source_tasks=["walker2d"]
        )
    table = A.transfer_metrics_table(A.load_evals(tmp_path), window=WINDOW)
    assert math.isnan(table.loc[table["kind"] == "transfer", "transfer_gain"].item())


def test_the_exact_test_has_no_power_below_its_floor():
    # 5 seeds: the least p is 2 / 32 = 0.0625 > 0.05, so not even a huge effect is ever detected
    assert P.power_at([5], difference=10.0, sd=1.0, level=0.05, simulations=200).tolist() == [0.0]
    assert P.power_at([6], difference=10.0, sd=1.0, level=0.05, simulations=200).tolist() == [1.0]
    # no spread: the fewest seeds whose floor 2 / 2^n is at the level, 6 at 0.05, 9 at 0.05 / 9 (2^9 = 512 >= 360)
    assert P.seeds_needed(1.0, 0.0, level=0.05, simulations=50) == 6
    assert P.seeds_needed(1.0, 0.0, level=0.05 / 9, simulations=50) == 9
    assert P.seeds_needed(0.0, 1.0, level=0.05) is None  # nothing to detect


def test_seeds_needed_for_an_effect_of_one_sd_is_near_the_t_tests():
    # a paired t-test at 0.05 needs 10 seeds for power 0.8 at an effect of 1 sd; the exact sign-flip test
    # at least as many (it is exact up to 12 seeds, normal above), seeded draws
    needed = P.seeds_needed(1.0, 1.0, level=0.05, simulations=400)
    assert 9 <= needed <= 13
    assert P.seeds_needed(1.0, 1.0, level=0.05, simulations=400) == needed  # seeded
    small = P.seeds_needed(0.25, 1.0, level=0.05, simulations=200)  # normal region: about 130 by the z formula
    assert 100 <= small <= 170
    assert P.seeds_needed(0.01, 1.0, level=0.05, simulations=100) is None  # beyond MAX_SEEDS


def test_study_power_reads_the_comparisons_of_a_report():
    comparisons = pd.DataFrame(
        [
            {
                "target": "hopper",
                "label": "transfer ω=0.2 (2 tasks)",
                "against": "baseline",
                "metric": "final",
                "test": "paired sign-flip",
                "n": 3,
                "difference": 2.0,
                "difference_sd": 0.0,
                "sd": 1.0,
                "sd_against": 1.0,
                "family": 1,
            },
            {
                "target": "hopper",
                "label": "transfer ω=0.2 (2 tasks)",
                "against": "baseline",
                "metric": "auc",
                "test": "unpaired permutation",
                "n": 3,
                "difference": 5.0,
                "difference_sd": math.nan,
                "sd": 1.0,
                "sd_against": 1.0,
                "family": 1,
            },
        ]
    )
    table = P.study_power(comparisons, simulations=100)
    paired, unpaired = table.to_dict("records")
    # constant differences: at 3 seeds the floor 0.25 is above 0.05; 6 seeds reach it
    assert (paired["power"], paired["seeds_needed"], paired["effect"]) == (0.0, 6, math.inf)
    assert unpaired["sd"] == 1.0 and unpaired["effect"] == pytest.approx(5 / math.sqrt(2))
    assert unpaired["seeds_needed"] == 4  # 3 a side cannot go below 2 / C(6, 3) = 0.1; 4 a side: 2 / 70
    assert bool(paired["within_one_std"]) is False and bool(unpaired["within_one_std"]) is False
    with pytest.raises(ValueError, match="power"):
        P.study_power(comparisons, power=1.5)


def test_the_papers_power_from_its_tables(capsys):
    table = P.paper_power(simulations=20)
    assert len(table) == 6 * 2 * 9 and set(table["family"]) == {18}  # a target's overall and final together
    row = table[
        (table["target"] == "halfcheetah")
        & (table["metric"] == "final")
        & (table["against"] == "baseline")
        & (table["label"] == "transfer ω=0.2 (2 tasks)")
    ].iloc[0]
    # Table 2's final: 2820 ± 297 from 2 tasks at omega 0.2, the baseline 2264 ± 160
    assert row["difference"] == 556 and row["sd"] == pytest.approx(math.hypot(297, 160))
    assert row["level"] == pytest.approx(0.05 / 18) and row["power"] == 0.0  # 3 seeds: the least p is 0.25
    from ftlkit.__main__ import main

    assert main(["power", "--paper", "--simulations", "20"]) == 0
    out = capsys.readouterr().out
    assert "| halfcheetah | transfer ω=0.2 (2 tasks) | baseline | final | 3 | 556 | 337 | 1.65 | 0.0028 | 0.00 |" in out
    assert (
        out.rstrip()
        .splitlines()[-1]
        .startswith(f"{int(table['within_one_std'].sum())} of 108 differences are within one std")
    )
    assert main(["power", "--paper", "--simulations", "5"]) == 2
    assert "simulations must be >= 10" in capsys.readouterr().err
