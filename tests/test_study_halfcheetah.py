"""The halfcheetah study's set-up (issue 27): its grid section, omegas with seeds of their own, its profile."""

import pytest

from ftlkit import study
from ftlkit.__main__ import main
from ftlkit.config import make_config, profile_path, read_yaml

SECTION = "cpu-halfcheetah"


def transfers(runs):
    """{omega: seeds} of the transfer runs."""
    out = {}
    for run in runs:
        if run.kind == "transfer":
            out.setdefault(run.omega, []).append(run.seed)
    return out


def test_the_study_is_one_source_5_baselines_and_19_transfers(capsys):
    runs = study.expand(study.GRID, SECTION)
    kinds = [run.kind for run in runs]
    assert (kinds.count("source"), kinds.count("baseline"), kinds.count("transfer"), kinds[-1]) == (1, 5, 19, "report")
    (source,) = [run for run in runs if run.kind == "source"]
    assert source.tasks == ("hopper", "ant") and source.steps == 100_000
    assert {run.tasks for run in runs if run.kind in ("baseline", "transfer")} == {("halfcheetah",)}
    assert {run.steps for run in runs if run.kind in ("baseline", "transfer")} == {50_000}
    stage1, stage2 = [0, 1, 2, 3, 4], [0, 1, 2]
    assert transfers(runs) == {0.2: stage1, 0.0: stage1, 0.1: stage2, 0.3: stage2, 0.5: stage2}
    assert sorted(run.seed for run in runs if run.kind == "baseline") == stage1
    assert study.load_grid(study.GRID, SECTION)["results"] == "results/cpu-halfcheetah"
    assert main(["study", "--profile", SECTION, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("26 runs:") and "transfer   19 runs" in out and "baseline    5 runs" in out


def test_seed_by_seed_each_omega_with_its_own_seeds():
    section = {
        "targets": {"walker2d": [["halfcheetah", "hopper"]]},
        "omegas": [0.2],
        "seeds": [0, 1],
        "omega_seeds": {0.5: [1, 2]},
        "source_seed": 0,
        "source_steps": 600,
        "target_steps": 600,
        "baseline": True,
    }
    names = [run.name for run in study.expand({"smoke": section}, "smoke")]
    assert names == [
        "source_halfcheetah+hopper_s0",
        "baseline_walker2d_s0",
        "transfer_walker2d_from_halfcheetah+hopper_w0.2_s0",
        "baseline_walker2d_s1",
        "transfer_walker2d_from_halfcheetah+hopper_w0.2_s1",
        "transfer_walker2d_from_halfcheetah+hopper_w0.5_s1",
        "transfer_walker2d_from_halfcheetah+hopper_w0.5_s2",
        "report",
    ]


@pytest.mark.parametrize(
    "omega_seeds, message",
    [
        ([0.1], "omega_seeds must map omegas"),
        ({1.5: [0]}, "omega_seeds must map omegas .numbers in .0, 1.."),
        ({0.2: [0]}, r"omega_seeds: omega \[0.2\] is in omegas too"),
        ({0.1: []}, "omega_seeds.0.1 must be a non-empty list of integers >= 0"),
        ({0.1: [-1]}, "omega_seeds.0.1 must be a non-empty list"),
    ],
)
def test_bad_omega_seeds_are_refused_naming_the_key(omega_seeds, message):
    section = {**study.load_grid(study.GRID, SECTION), "omega_seeds": omega_seeds}
    with pytest.raises(ValueError, match=message):
        study.load_grid({SECTION: section}, SECTION)


def test_the_profile_is_the_cpu_profile_with_3_episodes_per_evaluation():
    ours, cpu = (read_yaml(profile_path(name)) for name in (SECTION, "cpu"))
    differ = {key for key in ours.keys() | cpu.keys() if ours.get(key) != cpu.get(key)}
    assert differ == {"profile", "eval_episodes"} and ours["profile"] == SECTION
    assert make_config(SECTION).eval_episodes == 3
