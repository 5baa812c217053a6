"""The paper's facts (Sasso et al., Fractional Transfer Learning for Deep Model-Based
Reinforcement Learning), in one place: its targets, source sets, omegas, seeds and budgets,
and its reported numbers (paper_results.csv beside this file). The analysis compares against
these, the study's omega sweep, the command line and the report default to them, and
params/grid.yaml's `paper` section holds them (tests/test_study.py checks it against
grid_section()). The notebooks' parameters cells must hold literals: tests/test_notebooks.py
checks their defaults against these.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

# The targets in the order of the paper's tables.
TARGETS = ("halfcheetah", "hopper", "walker2d", "invertedpendulum", "inverteddoublependulum", "ant")
# Appendix "Experiment setup details": the n-task source set of a target is the first n of these.
SOURCE_SETS = {
    "halfcheetah": ("hopper", "ant", "walker2d", "invertedpendulum"),
    "hopper": ("halfcheetah", "walker2d", "ant", "invertedpendulum"),
    "walker2d": ("halfcheetah", "hopper", "ant", "invertedpendulum"),
    "invertedpendulum": ("halfcheetah", "inverteddoublependulum", "hopper", "ant"),
    "inverteddoublependulum": ("hopper", "invertedpendulum", "walker2d", "ant"),
    "ant": ("halfcheetah", "walker2d", "hopper", "invertedpendulum"),
}
SOURCE_COUNTS = (2, 3, 4)  # the source set sizes of every target
OMEGAS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
HEADLINE_OMEGA = 0.2  # the omega of the main tables and curves; 0.0 is the random-initialisation condition
SEEDS = 3  # per transfer and baseline condition; one source run per source set
SOURCE_STEPS = 2_000_000  # a source run's budget, all its tasks together
TARGET_STEPS = 1_000_000  # a transfer's and a baseline's budget
EVAL_EPISODES = 1  # episodes per evaluation and task (Dreamer v1's protocol)
FINAL_WINDOW = 100_000  # final performance: the evaluations of the last 100,000 environment steps
# The tables of paper_results.csv: mean and std of the overall and final return at omega 0.2
# and 0.0, and the omega sweeps of three targets.
TABLES = (
    "overall_omega0.2",
    "final_omega0.2",
    "overall_omega0.0",
    "final_omega0.0",
    "sweep_halfcheetah",
    "sweep_hopper",
    "sweep_inverteddoublependulum",
)
RESULTS = Path(__file__).with_name("paper_results.csv")


def source_sets(target: str) -> list[list[str]]:
    """The paper's 2, 3 and 4-task source sets of a target."""
    return [list(SOURCE_SETS[target][:n]) for n in SOURCE_COUNTS]


def grid_section() -> dict[str, Any]:
    """The paper's study as a grid section's keys (ftlkit.study.load_grid): every target with its
    source sets, the omegas, seeds, budgets and the report's omega and final window."""
    return {
        "targets": {target: source_sets(target) for target in TARGETS},
        "omegas": list(OMEGAS),
        "seeds": list(range(SEEDS)),
        "source_seed": 0,
        "source_steps": SOURCE_STEPS,
        "target_steps": TARGET_STEPS,
        "baseline": True,
        "report": {"omega": HEADLINE_OMEGA, "final_window": FINAL_WINDOW},
    }
